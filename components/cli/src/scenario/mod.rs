//! `dtp scenario`: the paper's Sec. V in one process, in simulated time.
#[derive(clap::Args)]
pub struct Args {}
pub fn run(_a: Args) -> i32 {
    eprintln!("dtp scenario: not implemented yet");
    1
}
