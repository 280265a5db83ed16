//! `dtp plan`: one horizon solve.
#[derive(clap::Args)]
pub struct Args {}
pub fn run(_a: Args) -> i32 {
    eprintln!("dtp plan: not implemented yet");
    1
}
