//! `dtp view`: serves a running system live to Foxglove over its WebSocket
//! protocol (`ws://HOST:PORT`, default `ws://127.0.0.1:8765`): every dtp key
//! with its JSON schema and the 3D scene (frame transforms, link geometry,
//! reference and actual tip, the predictive horizon), as a recording has
//! them. Runs until Ctrl-C.

use std::io::Write;
use std::path::PathBuf;

use dtp_params::Params;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub zenoh: dtp_peer::session::ZenohArgs,
    #[command(flatten)]
    pub names: dtp_peer::KeyArgs,
    /// The peers' parameter file (its robot section names the URDF; default
    /// the shipped arm).
    #[arg(long, value_name = "FILE")]
    pub params: Option<PathBuf>,
    /// Address to serve on.
    #[arg(long, default_value = "127.0.0.1")]
    pub host: String,
    /// Port to serve on (0 = any free port; the URL is printed).
    #[arg(long, default_value_t = 8765)]
    pub port: u16,
    /// Scene messages per second of system time.
    #[arg(long, default_value_t = dtp_record::scene::DEFAULT_HZ)]
    pub scene_hz: f64,
}

pub fn run(a: Args) -> i32 {
    dtp_peer::init_log();
    crate::exit_code("dtp view", view(&a))
}

fn view(a: &Args) -> anyhow::Result<()> {
    let bad = |e: String| anyhow::Error::new(crate::BadInput(e));
    let keys = a.names.keys().map_err(|e| bad(e.to_string()))?;
    if !(a.scene_hz.is_finite() && a.scene_hz >= 0.0) {
        return Err(bad("--scene-hz: must be >= 0".into()));
    }
    let params = Params::load_or_default(a.params.as_deref()).map_err(|e| bad(e.to_string()))?;
    let opts = dtp_record::live::ViewOptions {
        host: a.host.clone(),
        port: a.port,
        scene_hz: a.scene_hz,
        urdf: params.robot.urdf_text()?,
        base: params.robot.base.clone(),
        tip: params.robot.tip.clone(),
    };
    let stop = crate::stop_on_signals()?;
    let session = a.zenoh.open().map_err(|e| bad(e.to_string()))?;
    let st = dtp_record::live::serve(&session, &keys, &opts, &stop, |port| {
        println!("ws://{}:{port}", a.host);
        let _ = std::io::stdout().flush();
        eprintln!(
            "dtp view: serving {keys}/** to Foxglove on ws://{}:{port} (Ctrl-C to stop)",
            a.host
        );
    })?;
    eprintln!(
        "dtp view: {} messages, {} scenes, {} dropped",
        st.received, st.scenes, st.dropped
    );
    Ok(())
}
