//! `dtp interfaces`: the wire protocol, machine-readable (`--json`) or as a
//! table for people. Who publishes, subscribes, serves and asks what comes
//! from the peers' manifests with the default parameters.

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Print the JSON description (schema version, keys, a JSON Schema per message).
    #[arg(long)]
    pub json: bool,
    /// Print the key table as Markdown (docs/protocol.md's).
    #[arg(long, conflicts_with = "json")]
    pub markdown: bool,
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
    let topology = match dtp_params::machines::topology(&dtp_params::Params::default()) {
        Ok(t) => t,
        Err(e) => {
            eprintln!("dtp interfaces: {e}");
            return 1;
        }
    };
    if a.json {
        let d = description(&keys, &topology);
        println!("{}", serde_json::to_string_pretty(&d).unwrap_or_default());
        return 0;
    }
    if a.markdown {
        print!("{}", markdown(&keys, &topology));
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
    for k in keys.describe(&topology) {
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

/// The key table in Markdown: who publishes and subscribes each key from
/// the machines' manifests, with the tools and people beside them.
fn markdown(keys: &dtp_interfaces::Keys, topology: &dtp_interfaces::Topology) -> String {
    let base = format!("{keys}/");
    let mut s = format!(
        "| key (`{base}…`) | kind | publisher | subscribers | rate | payload |\n|---|---|---|---|---|---|\n"
    );
    for k in keys.describe(topology) {
        let payload = match k.reply {
            Some(r) => format!("`{}` → `{r}`", k.payload),
            None => format!("`{}`", k.payload),
        };
        s.push_str(&format!(
            "| `{}` | {} | {} | {} | {} | {payload} |\n",
            k.key.strip_prefix(&base).unwrap_or(&k.key),
            k.kind,
            k.publisher,
            k.subscribers,
            k.rate
        ));
    }
    s
}

/// The protocol's description (`dtp_interfaces::codec::describe`) and the
/// default parameters (`parameters`: every field of the parameter file with
/// its default, which the Python simulator reads instead of copying).
fn description(
    keys: &dtp_interfaces::Keys,
    topology: &dtp_interfaces::Topology,
) -> serde_json::Value {
    let mut d = dtp_interfaces::codec::describe(keys, topology);
    d["parameters"] = serde_json::to_value(dtp_params::Params::default()).unwrap_or_default();
    d
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use dtp_interfaces::Keys;

    /// docs/protocol.md's key table is `dtp interfaces --markdown`.
    #[test]
    fn the_protocol_pages_key_table_is_generated() {
        let page = include_str!("../../../docs/protocol.md");
        let begin = "<!-- generated: dtp interfaces --markdown -->\n";
        let from = page.find(begin).unwrap() + begin.len();
        let to = from + page[from..].find("<!-- end generated -->").unwrap();
        let t = dtp_params::machines::topology(&dtp_params::Params::default()).unwrap();
        assert!(
            page[from..to] == super::markdown(&Keys::default(), &t),
            "docs/protocol.md's key table is stale: paste `dtp interfaces --markdown` between its markers"
        );
    }

    /// `protocol.json` (what other languages load: the Python simulator
    /// does) is exactly what `dtp interfaces --json` prints.
    #[test]
    fn protocol_file_is_current() {
        let text = include_str!("../../interfaces/protocol.json");
        let t = dtp_params::machines::topology(&dtp_params::Params::default()).unwrap();
        let want = serde_json::to_string_pretty(&super::description(&Keys::default(), &t)).unwrap();
        assert!(
            text.trim_end() == want,
            "components/interfaces/protocol.json is stale: run `dtp interfaces --json > components/interfaces/protocol.json`"
        );
    }
}
