//! `dtp interfaces`: the wire protocol, machine-readable (`--json`) or as a
//! table for people.

use dtp_interfaces::Keys;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Print the JSON description (schema version, keys, a JSON Schema per message).
    #[arg(long)]
    pub json: bool,
    /// First chunk(s) of every key.
    #[arg(long, default_value = dtp_interfaces::keys::DEFAULT_PREFIX)]
    pub prefix: String,
    /// Robot name, second chunk of every key.
    #[arg(long, default_value = dtp_interfaces::keys::DEFAULT_ROBOT)]
    pub robot: String,
}

pub fn run(a: Args) -> i32 {
    let keys = match Keys::new(&a.prefix, &a.robot) {
        Ok(k) => k,
        Err(e) => {
            eprintln!("dtp interfaces: {e}");
            return 2;
        }
    };
    if a.json {
        let d = dtp_interfaces::codec::describe(&keys);
        println!("{}", serde_json::to_string_pretty(&d).unwrap_or_default());
        return 0;
    }
    println!(
        "schema {} · encoding {} · keys under {keys}/",
        dtp_interfaces::SCHEMA_VERSION,
        dtp_interfaces::ENCODING
    );
    println!(
        "{:<28} {:<11} {:<40} {:<36} {:<26} payload",
        "key", "kind", "publisher", "subscribers", "rate"
    );
    for k in keys.describe() {
        let payload = match k.reply {
            Some(r) => format!("{} -> {r}", k.payload),
            None => k.payload.to_string(),
        };
        println!(
            "{:<28} {:<11} {:<40} {:<36} {:<26} {payload}",
            k.key, k.kind, k.publisher, k.subscribers, k.rate
        );
    }
    0
}
