//! `dtp bench-loop`: placeholder.
#[derive(Debug, clap::Args)]
pub struct Args {}
pub fn run(_a: Args) -> i32 {
    1
}
