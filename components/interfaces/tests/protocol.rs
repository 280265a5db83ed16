//! `protocol.json` (keys and a JSON Schema per message, what other
//! languages load: the Python simulator does) is exactly what the code
//! describes. Regenerate it with
//! `dtp interfaces --json > components/interfaces/protocol.json`.

use dtp_interfaces::{codec::describe, Keys};

#[test]
fn protocol_file_is_current() {
    let text = include_str!("../protocol.json");
    let want = serde_json::to_string_pretty(&describe(&Keys::default())).expect("json");
    assert!(
        text.trim_end() == want,
        "components/interfaces/protocol.json is stale: run `dtp interfaces --json > components/interfaces/protocol.json`"
    );
}
