//! Publishing and receiving over the one codec, liveliness, queries.
//! Decoding happens in the subscriber callback; a malformed payload is
//! logged and dropped, never a panic (peers never trust the network).

use dtp_interfaces::{codec, Keys, Message, Msg, Topic};
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;
use zenoh::Wait;

use crate::PeerError;

/// Declares the publisher of `topic`: JSON encoding, express (no batching:
/// this is a control loop), blocking on congestion so lockstep never loses a
/// step, or dropping (`droppable`: the wall clock, see
/// `Machine::drop_when_congested`).
pub fn publisher(
    session: &zenoh::Session,
    keys: &Keys,
    topic: Topic,
    peer: &str,
    droppable: bool,
) -> Result<zenoh::pubsub::Publisher<'static>, PeerError> {
    let key = topic.key_of(keys, peer);
    session
        .declare_publisher(key.clone())
        .encoding(Encoding::APPLICATION_JSON)
        .congestion_control(if droppable {
            CongestionControl::Drop
        } else {
            CongestionControl::Block
        })
        .express(true)
        .wait()
        .map_err(|source| PeerError::Declare {
            what: "a publisher",
            key,
            source,
        })
}

/// Encodes and puts `m` on `publisher`; an encode or transport failure is
/// logged.
pub fn put(publisher: &zenoh::pubsub::Publisher<'static>, m: &Msg) {
    match m.encode() {
        Ok(bytes) => {
            if let Err(e) = publisher.put(bytes).wait() {
                tracing::warn!("put on {} failed: {e}", publisher.key_expr());
            }
        }
        Err(e) => tracing::warn!(
            "not publishing an invalid {} on {}: {e}",
            Msg::type_name(m.topic()),
            publisher.key_expr()
        ),
    }
}

/// Decodes a sample received on `topic` (whatever its declared encoding:
/// zenoh-cli's `put` sends `zenoh/bytes`), logging and dropping what does
/// not decode.
pub fn decode_sample(topic: Topic, sample: &Sample) -> Option<Msg> {
    let bytes = sample.payload().to_bytes();
    match Msg::decode(topic, &bytes) {
        Ok(m) => Some(m),
        Err(e) => {
            tracing::warn!(
                "dropped a malformed {} on {}: {e}",
                Msg::type_name(topic),
                sample.key_expr()
            );
            None
        }
    }
}

/// Declares a subscriber on `topic` calling `f` with every decoded message,
/// or `None` for a payload that did not decode (already logged), from the
/// puts of `origin`: `Remote` (other sessions only) for a peer alone on its
/// session, `Any` for peers sharing one (`dtp arm`; the shell's gate lets a
/// callback run inside the put that reaches it).
pub fn subscribe<F>(
    session: &zenoh::Session,
    keys: &Keys,
    topic: Topic,
    origin: zenoh::sample::Locality,
    f: F,
) -> Result<zenoh::pubsub::Subscriber<()>, PeerError>
where
    F: Fn(Option<Msg>) + Send + Sync + 'static,
{
    let key = topic.key(keys);
    session
        .declare_subscriber(key.clone())
        .allowed_origin(origin)
        .callback(move |sample| f(decode_sample(topic, &sample)))
        .wait()
        .map_err(|source| PeerError::Declare {
            what: "a subscriber",
            key,
            source,
        })
}

/// Declares this peer's liveliness token `…/ready/<peer>`.
pub fn ready_token(
    session: &zenoh::Session,
    keys: &Keys,
    peer: &str,
) -> Result<zenoh::liveliness::LivelinessToken, PeerError> {
    let key = keys.ready(peer);
    session
        .liveliness()
        .declare_token(key.clone())
        .wait()
        .map_err(|source| PeerError::Declare {
            what: "the liveliness token",
            key,
            source,
        })
}

/// Names of the peers whose liveliness tokens are alive now.
pub fn peers_alive(
    session: &zenoh::Session,
    keys: &Keys,
    timeout: std::time::Duration,
) -> Vec<String> {
    let mut names = Vec::new();
    let Ok(replies) = session
        .liveliness()
        .get(keys.ready_all())
        .timeout(timeout)
        .wait()
    else {
        return names;
    };
    while let Ok(r) = replies.recv() {
        if let Ok(s) = r.result() {
            if let Some(n) = s.key_expr().as_str().rsplit('/').next() {
                names.push(n.to_string());
            }
        }
    }
    names.sort();
    names.dedup();
    names
}

/// One `get` on `key` with an optional typed payload; returns the decoded
/// replies (malformed ones are logged and dropped).
pub fn query<Q: Message, R: Message>(
    session: &zenoh::Session,
    key: &str,
    payload: Option<&Q>,
    timeout: std::time::Duration,
) -> Result<Vec<R>, PeerError> {
    let mut get = session.get(key).timeout(timeout);
    if let Some(q) = payload {
        get = get
            .payload(codec::encode(q)?)
            .encoding(Encoding::APPLICATION_JSON);
    }
    let replies = get.wait().map_err(|source| PeerError::Query {
        key: key.to_string(),
        source,
    })?;
    let mut out = Vec::new();
    while let Ok(r) = replies.recv() {
        match r.result() {
            Ok(s) => match codec::decode::<R>(&s.payload().to_bytes()) {
                Ok(m) => out.push(m),
                Err(e) => tracing::warn!("dropped a malformed {} reply on {key}: {e}", R::NAME),
            },
            Err(e) => tracing::warn!("error reply on {key}: {:?}", e.payload().to_bytes()),
        }
    }
    Ok(out)
}
