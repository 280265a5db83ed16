//! Codec rows: encode and decode of each message type through the one codec,
//! exactly the peers' path (`Msg::encode` before a put, `Msg::decode` on a
//! sample), with the allocations per message counted; against the codec's
//! checked path alone (through a `serde_json::Value`, field by field: what
//! every payload took before the fast path, and what a malformed one takes).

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
        let note = if counting {
            json!(null)
        } else {
            json!("allocations not counted: the counting allocator is only in the dtp binary")
        };
        let row = |what: &str, label: String, samples, allocations, vs: Option<String>| {
            let r = Row::new(format!("codec.{name}.{what}"), "codec", label)
                .samples(samples)
                .extra(json!({"bytes": bytes.len(), "allocations_per_message": allocations, "note": note}));
            match vs {
                Some(id) => r.vs(id),
                None => r,
            }
        };
        let size = bytes.len();
        for checked in [true, false] {
            let (tag, label) = if checked {
                ("_checked", " (checked path)")
            } else {
                ("", "")
            };
            let encode = || {
                if checked {
                    m.encode_checked()
                } else {
                    m.encode()
                }
            };
            let decode = |b: &[u8]| {
                if checked {
                    Msg::decode_checked(topic, b)
                } else {
                    Msg::decode(topic, b)
                }
            };
            let enc = time_each(calls, |_| {
                let _ = std::hint::black_box(encode());
            });
            let enc_allocs = allocs(&mut || {
                let _ = std::hint::black_box(encode());
            });
            let dec = time_each(calls, |_| {
                let _ = std::hint::black_box(decode(std::hint::black_box(&bytes)));
            });
            let dec_allocs = allocs(&mut || {
                let _ = std::hint::black_box(decode(&bytes));
            });
            let vs = |what: &str| (!checked).then(|| format!("codec.{name}.{what}_checked"));
            out.push(row(
                &format!("encode{tag}"),
                format!("encode {name} ({size} B){label}"),
                enc,
                enc_allocs,
                vs("encode"),
            ));
            out.push(row(
                &format!("decode{tag}"),
                format!("decode {name} ({size} B){label}"),
                dec,
                dec_allocs,
                vs("decode"),
            ));
        }
    }
    out
}
