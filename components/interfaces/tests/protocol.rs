//! The protocol as the docs write it. (`protocol.json` is held to the code
//! by the `dtp` command's tests: its topology comes from the machines.)

/// Every `"schema": N` written in the docs (examples users paste into
/// zenoh-cli) is the version this build speaks.
#[test]
fn docs_write_the_current_schema_version() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let docs = [
        "README.md",
        "deploy/README.md",
        "components/pysim/README.md",
        "components/record/README.md",
        "docs/protocol.md",
    ];
    let mut found = 0;
    for doc in docs {
        let text = std::fs::read_to_string(root.join(doc)).expect(doc);
        for (i, _) in text.match_indices("\"schema\": ") {
            let n: String = text[i + 10..]
                .chars()
                .take_while(char::is_ascii_digit)
                .collect();
            assert_eq!(
                n,
                dtp_interfaces::SCHEMA_VERSION.to_string(),
                "{doc}: \"schema\": {n}"
            );
            found += 1;
        }
    }
    assert!(found >= 3, "only {found} schema examples in the docs");
}
