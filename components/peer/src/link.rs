//! Typed publishers and subscribers over the one codec. Decoding happens in
//! the subscriber callback; a malformed payload is logged and dropped, never
//! a panic (peers never trust the network).

use std::marker::PhantomData;

use dtp_interfaces::{codec, Message};
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;
use zenoh::Wait;

/// A typed publisher of one key.
pub struct Out<M> {
    publisher: zenoh::pubsub::Publisher<'static>,
    _m: PhantomData<fn(&M)>,
}

impl<M: Message> Out<M> {
    /// Declares the publisher: JSON encoding, express (no batching: this is a
    /// control loop), blocking on congestion so lockstep never loses a step.
    pub fn new(session: &zenoh::Session, key: String) -> Result<Self, String> {
        let publisher = session
            .declare_publisher(key.clone())
            .encoding(Encoding::APPLICATION_JSON)
            .congestion_control(CongestionControl::Block)
            .express(true)
            .wait()
            .map_err(|e| format!("cannot declare a publisher on {key}: {e}"))?;
        Ok(Out {
            publisher,
            _m: PhantomData,
        })
    }

    /// Encodes and publishes; an encode or transport failure is logged.
    pub fn put(&self, msg: &M) {
        match codec::encode(msg) {
            Ok(bytes) => {
                if let Err(e) = self.publisher.put(bytes).wait() {
                    tracing::warn!("put on {} failed: {e}", self.publisher.key_expr());
                }
            }
            Err(e) => tracing::warn!(
                "not publishing an invalid {} on {}: {e}",
                M::NAME,
                self.publisher.key_expr()
            ),
        }
    }
}

/// Decodes a sample's payload (whatever its declared encoding: zenoh-cli's
/// `put` sends `zenoh/bytes`), logging and dropping what does not decode.
pub fn decode_sample<M: Message>(sample: &Sample) -> Option<M> {
    let bytes = sample.payload().to_bytes();
    match codec::decode::<M>(&bytes) {
        Ok(m) => Some(m),
        Err(e) => {
            tracing::warn!(
                "dropped a malformed {} on {}: {e}",
                M::NAME,
                sample.key_expr()
            );
            None
        }
    }
}

/// Declares a subscriber calling `f` with every well-formed message.
pub fn subscribe<M, F>(
    session: &zenoh::Session,
    key: String,
    f: F,
) -> Result<zenoh::pubsub::Subscriber<()>, String>
where
    M: Message + Send + 'static,
    F: Fn(M) + Send + Sync + 'static,
{
    session
        .declare_subscriber(key.clone())
        .callback(move |sample| {
            if let Some(m) = decode_sample::<M>(&sample) {
                f(m)
            }
        })
        .wait()
        .map_err(|e| format!("cannot subscribe to {key}: {e}"))
}

/// [`subscribe`], handing each decoded message to `handler` with the shared
/// peer state locked (a poisoned lock drops the message).
pub fn subscribe_state<M, S>(
    session: &zenoh::Session,
    key: String,
    state: &std::sync::Arc<std::sync::Mutex<S>>,
    handler: fn(&mut S, M),
) -> Result<zenoh::pubsub::Subscriber<()>, String>
where
    M: Message + Send + 'static,
    S: Send + 'static,
{
    let state = state.clone();
    subscribe::<M, _>(session, key, move |m| {
        if let Ok(mut s) = state.lock() {
            handler(&mut s, m)
        }
    })
}

/// Declares this peer's liveliness token `…/ready/<peer>`.
pub fn ready_token(
    session: &zenoh::Session,
    keys: &dtp_interfaces::Keys,
    peer: &str,
) -> Result<zenoh::liveliness::LivelinessToken, String> {
    session
        .liveliness()
        .declare_token(keys.ready(peer))
        .wait()
        .map_err(|e| format!("cannot declare the liveliness token: {e}"))
}

/// Names of the peers whose liveliness tokens are alive now.
pub fn peers_alive(
    session: &zenoh::Session,
    keys: &dtp_interfaces::Keys,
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
) -> Result<Vec<R>, String> {
    let mut get = session.get(key).timeout(timeout);
    if let Some(q) = payload {
        let bytes = codec::encode(q).map_err(|e| e.to_string())?;
        get = get.payload(bytes).encoding(Encoding::APPLICATION_JSON);
    }
    let replies = get.wait().map_err(|e| format!("get {key}: {e}"))?;
    let mut out = Vec::new();
    while let Ok(r) = replies.recv() {
        match r.result() {
            Ok(s) => out.extend(decode_sample::<R>(s)),
            Err(e) => tracing::warn!("error reply on {key}: {:?}", e.payload().to_bytes()),
        }
    }
    Ok(out)
}

/// Replies to a query with an encoded message.
pub fn reply<M: Message>(q: &zenoh::query::Query, msg: &M) {
    match codec::encode(msg) {
        Ok(b) => {
            if let Err(e) = q
                .reply(q.key_expr().clone(), b)
                .encoding(Encoding::APPLICATION_JSON)
                .wait()
            {
                tracing::warn!("reply on {} failed: {e}", q.key_expr());
            }
        }
        Err(e) => tracing::warn!("not replying with an invalid {}: {e}", M::NAME),
    }
}
