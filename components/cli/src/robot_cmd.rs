//! `dtp robot`: inspect a URDF model.
#[derive(clap::Args)]
pub struct Args {}
pub fn run(_a: Args) -> i32 {
    eprintln!("dtp robot: not implemented yet");
    1
}
