//! `dtp interfaces`: the wire protocol, machine-readable (`--json`) or as a
//! table for people.

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Print the JSON description (schema version, keys, a JSON Schema per message).
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub names: dtp_peer::KeyArgs,
}

pub fn run(a: Args) -> i32 {
    let keys = match a.names.keys() {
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
