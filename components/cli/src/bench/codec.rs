//! Codec rows: encode and decode of each message type through the one codec,
//! exactly the peers' path (`Msg::encode` before a put, `Msg::decode` on a
//! sample), with the allocations per message counted.

use dtp_interfaces::Msg;
use serde_json::json;

use super::alloc;
use super::stats::{time_each, Row};

/// `calls` encodes and decodes of each message in `msgs`.
pub fn rows(msgs: &[Msg], calls: usize) -> Vec<Row> {
    let counting = alloc::installed();
    let mut out = Vec::new();
    for m in msgs {
        let topic = m.topic();
        let name = Msg::type_name(topic);
        let Ok(bytes) = m.encode() else {
            out.push(
                Row::new(format!("codec.{name}.encode"), "codec", name).skip("does not encode"),
            );
            continue;
        };
        let allocs = |f: &mut dyn FnMut()| -> serde_json::Value {
            if !counting {
                return serde_json::Value::Null;
            }
            let k = 100;
            let ((), n) = alloc::count(|| (0..k).for_each(|_| f()));
            json!(n as f64 / k as f64)
        };
        let enc = time_each(calls, |_| {
            let _ = std::hint::black_box(m.encode());
        });
        let enc_allocs = allocs(&mut || {
            let _ = std::hint::black_box(m.encode());
        });
        let dec = time_each(calls, |_| {
            let _ = std::hint::black_box(Msg::decode(topic, std::hint::black_box(&bytes)));
        });
        let dec_allocs = allocs(&mut || {
            let _ = std::hint::black_box(Msg::decode(topic, &bytes));
        });
        let note = if counting {
            json!(null)
        } else {
            json!("allocations not counted: the counting allocator is only in the dtp binary")
        };
        out.push(
            Row::new(
                format!("codec.{name}.encode"),
                "codec",
                format!("encode {name} ({} B)", bytes.len()),
            )
            .samples(enc)
            .extra(
                json!({"bytes": bytes.len(), "allocations_per_message": enc_allocs, "note": note}),
            ),
        );
        out.push(
            Row::new(
                format!("codec.{name}.decode"),
                "codec",
                format!("decode {name} ({} B)", bytes.len()),
            )
            .samples(dec)
            .extra(
                json!({"bytes": bytes.len(), "allocations_per_message": dec_allocs, "note": note}),
            ),
        );
    }
    out
}
