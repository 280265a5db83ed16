//! `dtp up`: placeholder while the scenario module lands.
#[derive(Debug, clap::Args)]
pub struct Args {}
pub fn run(_a: Args) -> i32 {
    1
}
