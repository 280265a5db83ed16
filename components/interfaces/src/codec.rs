//! The one codec of dtp: JSON objects carrying `"schema": SCHEMA_VERSION`.
//!
//! [`encode`] refuses what [`decode`] would refuse, so a peer never puts a
//! payload its peers drop. A well-formed payload takes the fast path: serde
//! straight between the bytes and the message, one allocation to encode (the
//! payload) and only the message's own vectors to decode. Anything else
//! takes the checked path ([`decode_checked`], [`encode_checked`]), which
//! checks the payload's shape against the message's field list
//! ([`Message::FIELDS`], also what [`describe`] publishes for other
//! implementations) before serde sees it, so every error names the offending
//! field: unknown schema version, missing or
//! unknown field, wrong array size, wrong type, non-finite number (serde
//! writes NaN/∞ as `null`; Python writes `NaN` tokens, which are not JSON).
//!
//! The zenoh encoding to set on puts is [`ENCODING`]; receivers must not
//! reject a payload for its encoding alone (zenoh-cli's `put` sends
//! `zenoh/bytes`).

use serde::{de::DeserializeOwned, Serialize};
use serde_json::{Map, Value};

use crate::msg::*;

/// Version of the message schema; every payload carries it as `"schema"`.
/// Version 2: `planner_status` may say `skipped`; the `health` key; goals
/// without a duration (time-optimal) and with an orientation; horizons with
/// a rotation plan; angular rates in references and EE states; the
/// interaction torque in joint states; holds of the orientation.
pub const SCHEMA_VERSION: u64 = 2;
/// Zenoh encoding of every payload.
pub const ENCODING: &str = "application/json";
/// Name of the version field.
pub const SCHEMA_FIELD: &str = "schema";

/// Why a payload was refused. `field` is a path such as `x[3][2]`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CodecError {
    #[error("payload is not valid JSON: {0}")]
    Json(String),
    #[error("payload contains a NaN/Infinity token, which JSON does not allow ({0}); send finite numbers")]
    NonFiniteToken(String),
    #[error("payload is not a JSON object")]
    NotObject,
    #[error("schema: missing (every message carries \"schema\": {SCHEMA_VERSION})")]
    MissingSchema,
    #[error("schema: version {found} is not supported (this build speaks {SCHEMA_VERSION})")]
    UnsupportedSchema { found: String },
    #[error("{field}: missing")]
    Missing { field: String },
    #[error("{field}: unknown field")]
    Unknown { field: String },
    #[error("{field}: not a finite number (NaN or infinity; serde writes those as null)")]
    NonFinite { field: String },
    #[error("{field}: expected {expected} elements, found {found}")]
    WrongSize {
        field: String,
        expected: usize,
        found: usize,
    },
    #[error("{field}: expected {expected}")]
    WrongType {
        field: String,
        expected: &'static str,
    },
    #[error("{field}: {reason}")]
    Invalid { field: String, reason: String },
    #[error("{message}: cannot serialise: {reason}")]
    Encode {
        message: &'static str,
        reason: String,
    },
}

impl CodecError {
    fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        CodecError::Invalid {
            field: field.into(),
            reason: reason.into(),
        }
    }
}

/// Type of one field, enough to check a payload and to describe it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Ty {
    /// A finite number.
    F64,
    /// A non-negative integer.
    U64,
    Bool,
    Str,
    /// `[f64; n]`.
    F64Array(usize),
    /// `Vec<f64>` (sizes checked across fields by [`Message::check`]).
    F64Vec,
    /// `Vec<[f64; n]>`.
    F64ArrayVec(usize),
    /// One of these strings.
    Enum(&'static [&'static str]),
    /// A nested object.
    Struct(&'static [Field]),
    /// An externally tagged enum: `{"variant": {fields…}}`.
    Tagged(&'static [(&'static str, &'static [Field])]),
    /// The inner type or `null`.
    Optional(&'static Ty),
}

/// One field of a message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Field {
    pub name: &'static str,
    pub ty: Ty,
    pub doc: &'static str,
}

const fn f(name: &'static str, ty: Ty, doc: &'static str) -> Field {
    Field { name, ty, doc }
}

/// A message type of the wire protocol.
pub trait Message: Serialize + DeserializeOwned {
    /// Type name (as in `dtp interfaces --json`).
    const NAME: &'static str;
    /// Fields, excluding `schema`.
    const FIELDS: &'static [Field];
    /// Checks across fields (consistent lengths, ordering, signs).
    fn check(&self) -> Result<(), CodecError> {
        Ok(())
    }
}

/// Room for a typical message, so the payload is one allocation.
const PAYLOAD_CAPACITY: usize = 1024;

/// Encodes `msg` as a JSON object with `"schema"`; refuses non-finite
/// numbers and inconsistent sizes, naming the field. A valid message is
/// written straight from the struct into one buffer; the checked path
/// ([`encode_checked`]) gives the error otherwise.
pub fn encode<M: Message>(msg: &M) -> Result<Vec<u8>, CodecError> {
    match encode_fast(msg) {
        Some(bytes) => Ok(bytes),
        None => encode_checked(msg),
    }
}

/// [`encode`] without the fast path (through a `serde_json::Value`, keys in
/// alphabetical order); the same acceptance as [`encode`].
pub fn encode_checked<M: Message>(msg: &M) -> Result<Vec<u8>, CodecError> {
    let v = serde_json::to_value(msg).map_err(|e| CodecError::Encode {
        message: M::NAME,
        reason: e.to_string(),
    })?;
    let Value::Object(mut map) = v else {
        return Err(CodecError::NotObject);
    };
    check_fields(&Path::Root, &map, M::FIELDS)?;
    msg.check()?;
    map.insert(SCHEMA_FIELD.to_string(), Value::from(SCHEMA_VERSION));
    serde_json::to_vec(&Value::Object(map)).map_err(|e| CodecError::Encode {
        message: M::NAME,
        reason: e.to_string(),
    })
}

/// Decodes a payload produced by [`encode`] (or any implementation that
/// follows [`describe`]). A well-formed payload is read straight into the
/// message; anything else goes through [`decode_checked`], which names the
/// field.
pub fn decode<M: Message>(bytes: &[u8]) -> Result<M, CodecError> {
    match decode_fast(bytes) {
        Some(m) => Ok(m),
        None => decode_checked(bytes),
    }
}

/// [`decode`] without the fast path: the payload is read into a
/// `serde_json::Value` and checked field by field first, so an error names
/// the field. The same answers as [`decode`], slower; what [`decode`] falls
/// back on.
pub fn decode_checked<M: Message>(bytes: &[u8]) -> Result<M, CodecError> {
    let v: Value = match serde_json::from_slice(bytes) {
        Ok(v) => v,
        Err(e) => {
            let text = String::from_utf8_lossy(bytes);
            if ["NaN", "Infinity"].iter().any(|t| text.contains(t)) {
                return Err(CodecError::NonFiniteToken(e.to_string()));
            }
            return Err(CodecError::Json(e.to_string()));
        }
    };
    let Value::Object(mut map) = v else {
        return Err(CodecError::NotObject);
    };
    match map.remove(SCHEMA_FIELD) {
        None => return Err(CodecError::MissingSchema),
        Some(s) if s.as_u64() == Some(SCHEMA_VERSION) => {}
        Some(s) => {
            return Err(CodecError::UnsupportedSchema {
                found: s.to_string(),
            })
        }
    }
    check_fields(&Path::Root, &map, M::FIELDS)?;
    let msg: M =
        serde_json::from_value(Value::Object(map)).map_err(|e| CodecError::Json(e.to_string()))?;
    msg.check()?;
    Ok(msg)
}

/// Where a value sits in a payload (`a.b[3]`), rendered only for an error:
/// a payload that checks out costs no string.
#[derive(Clone, Copy)]
enum Path<'a> {
    Root,
    Field(&'a Path<'a>, &'a str),
    Index(&'a Path<'a>, usize),
}

impl std::fmt::Display for Path<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Path::Root => Ok(()),
            Path::Field(Path::Root, name) => write!(f, "{name}"),
            Path::Field(p, name) => write!(f, "{p}.{name}"),
            Path::Index(p, i) => write!(f, "{p}[{i}]"),
        }
    }
}

fn check_fields(
    path: &Path<'_>,
    map: &Map<String, Value>,
    fields: &[Field],
) -> Result<(), CodecError> {
    for k in map.keys() {
        if !fields.iter().any(|f| f.name == k) {
            return Err(CodecError::Unknown {
                field: Path::Field(path, k).to_string(),
            });
        }
    }
    for fd in fields {
        let p = Path::Field(path, fd.name);
        match map.get(fd.name) {
            None if matches!(fd.ty, Ty::Optional(_)) => {}
            None => {
                return Err(CodecError::Missing {
                    field: p.to_string(),
                })
            }
            Some(v) => check_value(&p, v, &fd.ty)?,
        }
    }
    Ok(())
}

fn number(p: &Path<'_>, v: &Value) -> Result<(), CodecError> {
    match v {
        // serde_json numbers are always finite; null is what NaN/∞ become.
        Value::Number(_) => Ok(()),
        Value::Null => Err(CodecError::NonFinite {
            field: p.to_string(),
        }),
        _ => Err(CodecError::WrongType {
            field: p.to_string(),
            expected: "a number",
        }),
    }
}

fn array<'a>(
    p: &Path<'_>,
    v: &'a Value,
    size: Option<usize>,
) -> Result<&'a Vec<Value>, CodecError> {
    let Value::Array(a) = v else {
        return Err(CodecError::WrongType {
            field: p.to_string(),
            expected: "an array",
        });
    };
    if let Some(n) = size {
        if a.len() != n {
            return Err(CodecError::WrongSize {
                field: p.to_string(),
                expected: n,
                found: a.len(),
            });
        }
    }
    Ok(a)
}

fn numbers(p: &Path<'_>, v: &Value, size: Option<usize>) -> Result<(), CodecError> {
    for (i, x) in array(p, v, size)?.iter().enumerate() {
        number(&Path::Index(p, i), x)?;
    }
    Ok(())
}

fn check_value(p: &Path<'_>, v: &Value, ty: &Ty) -> Result<(), CodecError> {
    let wrong = |expected| CodecError::WrongType {
        field: p.to_string(),
        expected,
    };
    match ty {
        Ty::F64 => number(p, v),
        Ty::U64 => v
            .as_u64()
            .map(|_| ())
            .ok_or_else(|| wrong("a non-negative integer")),
        Ty::Bool => v
            .as_bool()
            .map(|_| ())
            .ok_or_else(|| wrong("true or false")),
        Ty::Str => v.as_str().map(|_| ()).ok_or_else(|| wrong("a string")),
        Ty::F64Array(n) => numbers(p, v, Some(*n)),
        Ty::F64Vec => numbers(p, v, None),
        Ty::F64ArrayVec(n) => {
            for (i, x) in array(p, v, None)?.iter().enumerate() {
                numbers(&Path::Index(p, i), x, Some(*n))?;
            }
            Ok(())
        }
        Ty::Enum(names) => match v.as_str() {
            Some(s) if names.contains(&s) => Ok(()),
            Some(s) => Err(CodecError::invalid(
                p.to_string(),
                format!("{s:?} is not one of {names:?}"),
            )),
            None => Err(wrong("a string")),
        },
        Ty::Struct(fields) => match v {
            Value::Object(m) => check_fields(p, m, fields),
            _ => Err(wrong("an object")),
        },
        Ty::Tagged(variants) => {
            let names = || variants.iter().map(|(n, _)| *n).collect::<Vec<&str>>();
            let Value::Object(m) = v else {
                return Err(wrong("an object with one variant key"));
            };
            if m.len() != 1 {
                return Err(CodecError::invalid(
                    p.to_string(),
                    format!("expected exactly one of {:?}", names()),
                ));
            }
            let (k, inner) = m
                .iter()
                .next()
                .ok_or_else(|| wrong("an object with one variant key"))?;
            let Some((_, fields)) = variants.iter().find(|(n, _)| n == k) else {
                return Err(CodecError::invalid(
                    p.to_string(),
                    format!("{k:?} is not one of {:?}", names()),
                ));
            };
            match inner {
                Value::Object(im) => check_fields(&Path::Field(p, k), im, fields),
                _ => Err(CodecError::WrongType {
                    field: Path::Field(p, k).to_string(),
                    expected: "an object",
                }),
            }
        }
        Ty::Optional(inner) => match v {
            Value::Null => Ok(()),
            _ => check_value(p, v, inner),
        },
    }
}

fn positive(field: &str, v: f64) -> Result<(), CodecError> {
    if v > 0.0 {
        Ok(())
    } else {
        Err(CodecError::invalid(field, format!("must be > 0, got {v}")))
    }
}

fn non_negative(field: &str, v: f64) -> Result<(), CodecError> {
    if v >= 0.0 {
        Ok(())
    } else {
        Err(CodecError::invalid(field, format!("must be >= 0, got {v}")))
    }
}

// ------------------------------------------------------------ fast paths
//
// A well-formed payload is written and read straight between the message
// and the bytes (serde, no `serde_json::Value`, no strings); anything the
// fast path does not take goes through the checked path above, which names
// the field. The fast path takes nothing the checked one refuses: every
// message struct denies unknown fields, its optional fields are `Option`s
// (absent or null: `None`, as `Ty::Optional`), a JSON `null` where a number
// belongs fails serde, and the schema version is checked here. The codec
// tests hold the two paths to the same answers on valid and broken payloads.

/// The payload as written: `"schema"` first, then the message's fields.
#[derive(Serialize)]
struct Versioned<'a, M> {
    schema: u64,
    #[serde(flatten)]
    msg: &'a M,
}

/// Writes `msg` with serde into one buffer; `None` if it has a number serde
/// would write as `null` (NaN, ∞) or anything else the checked path must
/// judge.
fn encode_fast<M: Message>(msg: &M) -> Option<Vec<u8>> {
    msg.check().ok()?;
    let mut out = Vec::with_capacity(PAYLOAD_CAPACITY);
    serde_json::to_writer(
        &mut out,
        &Versioned {
            schema: SCHEMA_VERSION,
            msg,
        },
    )
    .ok()?;
    // Optional fields are skipped when `None`, so a `null` is a non-finite
    // number (or text that reads "null": the checked path decides).
    (!out.windows(4).any(|w| w == b"null")).then_some(out)
}

/// A message read with its `"schema"` field taken out of the map on the way
/// (wherever it sits), without buffering the payload.
struct Unversioned<M>(M);

impl<'de, M: serde::Deserialize<'de>> serde::Deserialize<'de> for Unversioned<M> {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_map(UnversionedVisitor(std::marker::PhantomData))
    }
}

struct UnversionedVisitor<M>(std::marker::PhantomData<M>);

impl<'de, M: serde::Deserialize<'de>> serde::de::Visitor<'de> for UnversionedVisitor<M> {
    type Value = Unversioned<M>;

    fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("a message object")
    }

    fn visit_map<A: serde::de::MapAccess<'de>>(self, map: A) -> Result<Self::Value, A::Error> {
        use serde::de::Error;
        let mut rest = WithoutSchema {
            inner: map,
            schema: None,
        };
        // The message's own visitor reads the map to its end (serde_json
        // refuses anything left after it).
        let msg = M::deserialize(serde::de::value::MapAccessDeserializer::new(&mut rest))?;
        match rest.schema {
            Some(SCHEMA_VERSION) => Ok(Unversioned(msg)),
            _ => Err(A::Error::custom("schema")),
        }
    }
}

/// The map of a payload without its `"schema"` entry (kept aside).
struct WithoutSchema<A> {
    inner: A,
    schema: Option<u64>,
}

/// A map key, borrowed from the payload when it has no escapes.
enum Key<'de> {
    Borrowed(&'de str),
    Owned(String),
}

impl<'de> serde::Deserialize<'de> for Key<'de> {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = Key<'de>;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("a field name")
            }
            fn visit_borrowed_str<E>(self, s: &'de str) -> Result<Key<'de>, E> {
                Ok(Key::Borrowed(s))
            }
            fn visit_str<E>(self, s: &str) -> Result<Key<'de>, E> {
                Ok(Key::Owned(s.to_owned()))
            }
        }
        d.deserialize_str(V)
    }
}

impl<'de, A: serde::de::MapAccess<'de>> serde::de::MapAccess<'de> for WithoutSchema<A> {
    type Error = A::Error;

    fn next_key_seed<K: serde::de::DeserializeSeed<'de>>(
        &mut self,
        seed: K,
    ) -> Result<Option<K::Value>, A::Error> {
        use serde::de::{value, Error, IntoDeserializer};
        loop {
            let key = match self.inner.next_key::<Key<'de>>()? {
                None => return Ok(None),
                Some(k) => k,
            };
            let name = match &key {
                Key::Borrowed(s) => *s,
                Key::Owned(s) => s.as_str(),
            };
            if name == SCHEMA_FIELD {
                if self.schema.is_some() {
                    return Err(A::Error::custom("duplicate schema"));
                }
                self.schema = Some(self.inner.next_value()?);
                continue;
            }
            return match key {
                Key::Borrowed(s) => seed
                    .deserialize(value::BorrowedStrDeserializer::<A::Error>::new(s))
                    .map(Some),
                Key::Owned(s) => seed.deserialize(s.into_deserializer()).map(Some),
            };
        }
    }

    fn next_value_seed<V: serde::de::DeserializeSeed<'de>>(
        &mut self,
        seed: V,
    ) -> Result<V::Value, A::Error> {
        self.inner.next_value_seed(seed)
    }
}

fn decode_fast<M: Message>(bytes: &[u8]) -> Option<M> {
    let Unversioned(msg) = serde_json::from_slice::<Unversioned<M>>(bytes).ok()?;
    msg.check().ok()?;
    Some(msg)
}

// ---------------------------------------------------------------- messages

const V3: Ty = Ty::F64Array(3);
const QUAT: Ty = Ty::F64Array(4);

const GOAL_FIELDS: &[Field] = &[
    f(
        "target",
        V3,
        "target position, base frame, m (reached at rest)",
    ),
    f(
        "duration",
        Ty::Optional(&Ty::F64),
        "time to reach the target after acceptance, s (> 0); null or absent: as soon as the limits allow",
    ),
    f(
        "orientation",
        Ty::Optional(&QUAT),
        "orientation to reach, xyzw, base frame (unit within 1e-3); null or absent: keep the orientation",
    ),
];

const ROTATION_FIELDS: &[Field] = &[
    f(
        "origin_xyzw",
        QUAT,
        "q_0: orientation the rotation vectors are relative to, base frame (unit)",
    ),
    f(
        "x",
        Ty::F64ArrayVec(STATE_DIM),
        "rotation-vector states [phx,phxd,phxdd,phy,..] (rad, rad/s, rad/s^2), q(t_i) = exp(phi_i) * q_0, as many as t",
    ),
];

/// A quaternion must be a unit one within this (it is normalised on use).
pub const QUATERNION_NORM_TOL: f64 = 1e-3;

fn unit_quaternion(field: &str, q: &[f64; 4]) -> Result<(), CodecError> {
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if (n - 1.0).abs() <= QUATERNION_NORM_TOL {
        Ok(())
    } else {
        Err(CodecError::invalid(
            field,
            format!("must be a unit quaternion (norm {n})"),
        ))
    }
}

impl Message for Horizon {
    const NAME: &'static str = "Horizon";
    const FIELDS: &'static [Field] = &[
        f("id", Ty::U64, "increasing horizon id k"),
        f("goal_id", Ty::U64, "goal this horizon drives to"),
        f(
            "kind",
            Ty::Enum(&["plan", "hold"]),
            "plan: QP solution; hold: keep the position",
        ),
        f("t", Ty::F64Vec, "t_{k,0..N}, strictly increasing, s"),
        f(
            "x",
            Ty::F64ArrayVec(STATE_DIM),
            "x_{k,0..N}, [X,Xd,Xdd,Y,Yd,Ydd,Z,Zd,Zdd]",
        ),
        f(
            "rotation",
            Ty::Optional(&Ty::Struct(ROTATION_FIELDS)),
            "orientation plan (goals with an orientation); absent: hold the orientation",
        ),
    ];
    fn check(&self) -> Result<(), CodecError> {
        if let Some(r) = &self.rotation {
            if r.x.len() != self.t.len() {
                return Err(CodecError::WrongSize {
                    field: "rotation.x".into(),
                    expected: self.t.len(),
                    found: r.x.len(),
                });
            }
            unit_quaternion("rotation.origin_xyzw", &r.origin_xyzw)?;
        }
        if self.t.is_empty() {
            return Err(CodecError::invalid("t", "must hold at least one time"));
        }
        if self.x.len() != self.t.len() {
            return Err(CodecError::WrongSize {
                field: "x".into(),
                expected: self.t.len(),
                found: self.x.len(),
            });
        }
        if let Some(i) = self.t.windows(2).position(|w| w[1] <= w[0]) {
            return Err(CodecError::invalid(
                format!("t[{}]", i + 1),
                "times must be strictly increasing",
            ));
        }
        Ok(())
    }
}

impl Message for Reference {
    const NAME: &'static str = "Reference";
    const FIELDS: &'static [Field] = &[
        f("t", Ty::F64, "time of the tick, s"),
        f(
            "horizon_id",
            Ty::U64,
            "horizon interpolated (0 before the first)",
        ),
        f("position", V3, "m"),
        f("velocity", V3, "m/s"),
        f("acceleration", V3, "m/s^2"),
        f("quaternion_xyzw", QUAT, "orientation reference"),
        f(
            "angular_velocity",
            V3,
            "of the orientation reference, rad/s",
        ),
        f(
            "angular_acceleration",
            V3,
            "of the orientation reference, rad/s^2",
        ),
        f(
            "locked",
            Ty::Bool,
            "locking condition (eq. 13, or theta_max) active",
        ),
        f("t_cum", Ty::F64, "locked time on horizon_id (eq. 14), s"),
    ];
}

impl Message for LockState {
    const NAME: &'static str = "LockState";
    const FIELDS: &'static [Field] = &[
        f("t", Ty::F64, "time of the report, s"),
        f("horizon_id", Ty::U64, "horizon whose locked time is t_cum"),
        f("locked", Ty::Bool, "locking condition active"),
        f("t_cum", Ty::F64, "locked time accumulated, s (>= 0)"),
    ];
    fn check(&self) -> Result<(), CodecError> {
        non_negative("t_cum", self.t_cum)
    }
}

impl Message for EeState {
    const NAME: &'static str = "EeState";
    const FIELDS: &'static [Field] = &[
        f("t", Ty::F64, "measurement time, s"),
        f("position", V3, "m, base frame"),
        f("velocity", V3, "m/s"),
        f("acceleration", V3, "m/s^2"),
        f("quaternion_xyzw", QUAT, "tip orientation"),
        f("angular_velocity", V3, "rad/s, base frame"),
        f("angular_acceleration", V3, "rad/s^2 (filtered estimate)"),
        f(
            "estimated_force",
            Ty::Optional(&V3),
            "external force on the tip estimated by the controller's momentum observer, N, base frame; absent without an observer",
        ),
    ];
}

impl Message for Goal {
    const NAME: &'static str = "Goal";
    const FIELDS: &'static [Field] = GOAL_FIELDS;
    fn check(&self) -> Result<(), CodecError> {
        if let Some(d) = self.duration {
            positive("duration", d)?;
        }
        if let Some(q) = &self.orientation {
            unit_quaternion("orientation", q)?;
        }
        Ok(())
    }
}

impl Message for GoalReply {
    const NAME: &'static str = "GoalReply";
    const FIELDS: &'static [Field] = &[
        f("accepted", Ty::Bool, "goal adopted"),
        f("goal_id", Ty::U64, "id of the goal, 0 if none"),
        f(
            "reason",
            Ty::Str,
            "why it was rejected; empty when accepted",
        ),
        f(
            "goal",
            Ty::Optional(&Ty::Struct(GOAL_FIELDS)),
            "the goal, or null",
        ),
    ];
    fn check(&self) -> Result<(), CodecError> {
        match &self.goal {
            Some(g) => g
                .check()
                .map_err(|e| CodecError::invalid("goal", e.to_string())),
            None => Ok(()),
        }
    }
}

impl Message for JointState {
    const NAME: &'static str = "JointState";
    const FIELDS: &'static [Field] = &[
        f("t", Ty::F64, "simulation/measurement time, s"),
        f("seq", Ty::U64, "step counter"),
        f("q", Ty::F64Vec, "joint positions, rad"),
        f(
            "qd",
            Ty::F64Vec,
            "joint velocities, rad/s (same length as q)",
        ),
        f(
            "tau",
            Ty::F64Vec,
            "torque applied in the last step, N m (length of q, or empty)",
        ),
        f(
            "interaction_force",
            V3,
            "force of the environment on the tip, N",
        ),
        f(
            "interaction_torque",
            V3,
            "moment of the environment on the tip (about its origin), N m",
        ),
    ];
    fn check(&self) -> Result<(), CodecError> {
        let n = self.q.len();
        if self.qd.len() != n {
            return Err(CodecError::WrongSize {
                field: "qd".into(),
                expected: n,
                found: self.qd.len(),
            });
        }
        if !self.tau.is_empty() && self.tau.len() != n {
            return Err(CodecError::WrongSize {
                field: "tau".into(),
                expected: n,
                found: self.tau.len(),
            });
        }
        Ok(())
    }
}

impl Message for TorqueCommand {
    const NAME: &'static str = "TorqueCommand";
    const FIELDS: &'static [Field] = &[
        f("t", Ty::F64, "time of the joint state answered, s"),
        f("seq", Ty::U64, "JointState.seq answered"),
        f("tau", Ty::F64Vec, "joint torques, N m"),
    ];
    fn check(&self) -> Result<(), CodecError> {
        if self.tau.is_empty() {
            return Err(CodecError::invalid("tau", "must not be empty"));
        }
        Ok(())
    }
}

const HOLD_FIELDS: &[Field] = &[
    f("stiffness", Ty::F64, "N/m (>= 0)"),
    f("damping", Ty::F64, "N s/m (>= 0)"),
    f(
        "rot_stiffness",
        Ty::Optional(&Ty::F64),
        "N m/rad (>= 0); null or absent: 0 (the orientation is free)",
    ),
    f(
        "rot_damping",
        Ty::Optional(&Ty::F64),
        "N m s/rad (>= 0); null or absent: 0",
    ),
];
const PUSH_FIELDS: &[Field] = &[
    f("force", V3, "N, base frame"),
    f("ramp", Ty::F64, "ramp-up time, s (>= 0, 0 = step)"),
];

impl Message for Disturbance {
    const NAME: &'static str = "Disturbance";
    const FIELDS: &'static [Field] = &[
        f("t_start", Ty::F64, "s"),
        f("t_end", Ty::F64, "s (>= t_start)"),
        f(
            "kind",
            Ty::Tagged(&[("hold", HOLD_FIELDS), ("push", PUSH_FIELDS)]),
            "{\"hold\": {stiffness, damping, rot_stiffness?, rot_damping?}} or {\"push\": {force, ramp}}",
        ),
    ];
    fn check(&self) -> Result<(), CodecError> {
        if self.t_end < self.t_start {
            return Err(CodecError::invalid("t_end", "must be >= t_start"));
        }
        match self.kind {
            DisturbanceKind::Hold {
                stiffness,
                damping,
                rot_stiffness,
                rot_damping,
            } => {
                non_negative("kind.hold.stiffness", stiffness)?;
                non_negative("kind.hold.damping", damping)?;
                non_negative("kind.hold.rot_stiffness", rot_stiffness.unwrap_or(0.0))?;
                non_negative("kind.hold.rot_damping", rot_damping.unwrap_or(0.0))
            }
            DisturbanceKind::Push { ramp, .. } => non_negative("kind.push.ramp", ramp),
        }
    }
}

impl Message for ActiveGoal {
    const NAME: &'static str = "ActiveGoal";
    const FIELDS: &'static [Field] = &[
        f("goal_id", Ty::U64, "id of the goal"),
        f("goal", Ty::Struct(GOAL_FIELDS), "the goal"),
        f("t_accepted", Ty::F64, "time it was accepted, s"),
    ];
    fn check(&self) -> Result<(), CodecError> {
        self.goal
            .check()
            .map_err(|e| CodecError::invalid("goal", e.to_string()))?;
        if self.goal.duration.is_none() {
            return Err(CodecError::invalid(
                "goal.duration",
                "an active goal has its chosen duration",
            ));
        }
        Ok(())
    }
}

const FAULT_FIELDS: &[Field] = &[
    f(
        "kind",
        Ty::Enum(&FaultKind::NAMES),
        "torque_timeout, deadline_missed, startup, reference_stale, reference_far, joint_state_stale, ee_stale, lock_stale, planner_silent, arm_stopped",
    ),
    f("t", Ty::F64, "when it started, s"),
    f("detail", Ty::Str, "what happened"),
];
const DROP_FIELDS: &[Field] = &[
    f("malformed", Ty::U64, "did not decode"),
    f(
        "out_of_step",
        Ty::U64,
        "lockstep: time or seq cannot belong to the current step",
    ),
    f(
        "out_of_order",
        Ty::U64,
        "older than what the peer has (a copy of a message already taken is no drop)",
    ),
    f("refused", Ty::U64, "well formed but refused"),
];

impl Message for Health {
    const NAME: &'static str = "Health";
    const FIELDS: &'static [Field] = &[
        f("t", Ty::F64, "time of the report, s"),
        f("peer", Ty::Str, "planner, selector, controller or sim"),
        f(
            "state",
            Ty::Enum(&["ok", "holding", "stopped"]),
            "ok; holding (safe state, an input missing or refused); stopped (protective stop)",
        ),
        f(
            "last_fault",
            Ty::Optional(&Ty::Struct(FAULT_FIELDS)),
            "the fault holding the state, or the last one; absent or null if none yet",
        ),
        f("faults", Ty::U64, "faults entered since start"),
        f(
            "dropped",
            Ty::Struct(DROP_FIELDS),
            "messages dropped, by reason",
        ),
        f("deadlines_missed", Ty::U64, "sim: late torque commands"),
    ];
    fn check(&self) -> Result<(), CodecError> {
        crate::keys::validate_name("peer", &self.peer)
            .map_err(|e| CodecError::invalid("peer", e.to_string()))
    }
}

impl Message for Clock {
    const NAME: &'static str = "Clock";
    const FIELDS: &'static [Field] = &[f("t", Ty::F64, "simulated time, s")];
}

impl Message for PlannerStatus {
    const NAME: &'static str = "PlannerStatus";
    const FIELDS: &'static [Field] = &[
        f("t", Ty::F64, "time the run was sampled at, s"),
        f("goal_id", Ty::U64, "active goal"),
        f(
            "horizon_id",
            Ty::U64,
            "horizon published by the run, 0 if none",
        ),
        f(
            "status",
            Ty::Enum(&RunStatus::NAMES),
            "outcome: no_goal, missed, idle, solved, infeasible_kept, infeasible_hold, finishing",
        ),
        f("locked", Ty::Bool, "locking condition seen by the run"),
        f(
            "estimated_ct",
            Ty::F64,
            "t_ct assumed by the run (eq. 15), s",
        ),
        f(
            "computation_time",
            Ty::F64,
            "measured on the active clock, s",
        ),
        f("t_cum_used", Ty::F64, "locked time used (eqs. 16-17), s"),
    ];
}

// ------------------------------------------------------------- description

fn ty_schema(ty: &Ty) -> Value {
    use serde_json::json;
    let num = json!({"type": "number"});
    match ty {
        Ty::F64 => num,
        Ty::U64 => json!({"type": "integer", "minimum": 0}),
        Ty::Bool => json!({"type": "boolean"}),
        Ty::Str => json!({"type": "string"}),
        Ty::F64Array(n) => json!({"type": "array", "items": num, "minItems": n, "maxItems": n}),
        Ty::F64Vec => json!({"type": "array", "items": num}),
        Ty::F64ArrayVec(n) => json!({"type": "array", "items":
            {"type": "array", "items": num, "minItems": n, "maxItems": n}}),
        Ty::Enum(names) => json!({"type": "string", "enum": names}),
        Ty::Struct(fields) => object_schema(fields, false),
        Ty::Tagged(variants) => json!({"oneOf": variants.iter().map(|(n, fs)| json!({
            "type": "object",
            "properties": {*n: object_schema(fs, false)},
            "required": [n],
            "additionalProperties": false,
        })).collect::<Vec<_>>()}),
        Ty::Optional(inner) => json!({"anyOf": [ty_schema(inner), {"type": "null"}]}),
    }
}

fn object_schema(fields: &[Field], with_schema: bool) -> Value {
    let mut props = Map::new();
    let mut required = Vec::new();
    if with_schema {
        props.insert(
            SCHEMA_FIELD.into(),
            serde_json::json!({"const": SCHEMA_VERSION}),
        );
        required.push(Value::from(SCHEMA_FIELD));
    }
    for fd in fields {
        let mut s = ty_schema(&fd.ty);
        if let Value::Object(m) = &mut s {
            m.insert("description".into(), Value::from(fd.doc));
        }
        props.insert(fd.name.into(), s);
        if !matches!(fd.ty, Ty::Optional(_)) {
            required.push(Value::from(fd.name));
        }
    }
    serde_json::json!({
        "type": "object",
        "properties": props,
        "required": required,
        "additionalProperties": false,
    })
}

/// JSON Schema (draft 2020-12 subset) of one message, `schema` included.
pub fn json_schema<M: Message>() -> Value {
    let mut s = object_schema(M::FIELDS, true);
    if let Value::Object(m) = &mut s {
        m.insert("title".into(), Value::from(M::NAME));
    }
    s
}

/// A JSON Schema per message type, by name.
pub fn message_schemas() -> Map<String, Value> {
    let mut messages = Map::new();
    fn add<M: Message>(m: &mut Map<String, Value>) {
        m.insert(M::NAME.into(), json_schema::<M>());
    }
    add::<Horizon>(&mut messages);
    add::<Reference>(&mut messages);
    add::<LockState>(&mut messages);
    add::<EeState>(&mut messages);
    add::<JointState>(&mut messages);
    add::<TorqueCommand>(&mut messages);
    add::<Goal>(&mut messages);
    add::<GoalReply>(&mut messages);
    add::<ActiveGoal>(&mut messages);
    add::<Disturbance>(&mut messages);
    add::<Clock>(&mut messages);
    add::<PlannerStatus>(&mut messages);
    add::<Health>(&mut messages);
    messages
}

/// Machine-readable description of the protocol: schema version, encoding,
/// every key with who publishes and subscribes it, the peers' manifests on
/// both clocks (`topology`), and a JSON Schema per message. `dtp interfaces
/// --json` prints it (with the default parameters' manifests).
pub fn describe(keys: &crate::keys::Keys, topology: &crate::topology::Topology) -> Value {
    let messages = message_schemas();
    serde_json::json!({
        "schema_version": SCHEMA_VERSION,
        "schema_field": SCHEMA_FIELD,
        "encoding": ENCODING,
        "key_base": keys.to_string(),
        "keys": keys.describe(topology),
        "topology": topology.to_json(),
        "messages": messages,
    })
}
