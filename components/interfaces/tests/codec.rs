//! Codec round trips (property tests, fixed seed) and rejections of
//! malformed payloads, each checked against the field the error must name.

#![allow(clippy::unwrap_used)] // tests: a panic is the failure report

use dtp_interfaces::codec::{
    decode, decode_checked, encode, encode_checked, json_schema, message_schemas, CodecError,
};
use dtp_interfaces::*;
use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed};
use serde_json::{json, Value};

const SEED: u64 = 0xD7_2026;

fn cfg() -> Config {
    Config {
        cases: 256,
        rng_seed: RngSeed::Fixed(SEED),
        failure_persistence: None,
        ..Config::default()
    }
}

fn num() -> impl Strategy<Value = f64> {
    // Finite values of every magnitude, including subnormals and -0.0.
    prop_oneof![
        -1e3..1e3f64,
        any::<f64>().prop_filter("finite", |x| x.is_finite()),
        Just(-0.0),
        Just(f64::MIN_POSITIVE / 4.0),
    ]
}
fn v3() -> impl Strategy<Value = [f64; 3]> {
    [num(), num(), num()]
}
fn v4() -> impl Strategy<Value = [f64; 4]> {
    [num(), num(), num(), num()]
}
fn cart() -> impl Strategy<Value = CartState> {
    proptest::array::uniform9(num())
}
/// A unit quaternion (normalised from a random direction in R⁴).
fn unit_quat() -> impl Strategy<Value = [f64; 4]> {
    [-1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64]
        .prop_filter("not tiny", |q| q.iter().map(|v| v * v).sum::<f64>() > 1e-3)
        .prop_map(|q| {
            let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
            q.map(|v| v / n)
        })
}

fn horizon() -> impl Strategy<Value = Horizon> {
    (
        any::<u64>(),
        any::<u64>(),
        prop_oneof![Just(HorizonKind::Plan), Just(HorizonKind::Hold)],
        -10.0..10.0f64,
        proptest::collection::vec((1e-6..1.0f64, cart(), cart()), 1..40),
        proptest::option::of(unit_quat()),
    )
        .prop_map(|(id, goal_id, kind, t0, steps, origin)| {
            let mut t = Vec::new();
            let mut x = Vec::new();
            let mut r = Vec::new();
            let mut ti = t0;
            for (dt, xi, ri) in steps {
                t.push(ti);
                x.push(xi);
                r.push(ri);
                ti += dt;
            }
            Horizon {
                id,
                goal_id,
                kind,
                t,
                x,
                rotation: origin.map(|origin_xyzw| RotationPlan { origin_xyzw, x: r }),
            }
        })
}

fn joint_state() -> impl Strategy<Value = JointState> {
    (1usize..9).prop_flat_map(|n| {
        (
            num(),
            any::<u64>(),
            proptest::collection::vec(num(), n),
            proptest::collection::vec(num(), n),
            proptest::collection::vec(num(), n),
            v3(),
            v3(),
        )
            .prop_map(
                |(t, seq, q, qd, tau, interaction_force, interaction_torque)| JointState {
                    t,
                    seq,
                    q: q.into(),
                    qd: qd.into(),
                    tau: tau.into(),
                    interaction_force,
                    interaction_torque,
                },
            )
    })
}

fn disturbance() -> impl Strategy<Value = Disturbance> {
    (
        -10.0..10.0f64,
        0.0..10.0f64,
        prop_oneof![
            (
                0.0..1e5f64,
                0.0..1e3f64,
                proptest::option::of(0.0..1e3f64),
                proptest::option::of(0.0..1e2f64)
            )
                .prop_map(|(stiffness, damping, rot_stiffness, rot_damping)| {
                    DisturbanceKind::Hold {
                        stiffness,
                        damping,
                        rot_stiffness,
                        rot_damping,
                    }
                }),
            (v3(), 0.0..2.0f64).prop_map(|(force, ramp)| DisturbanceKind::Push { force, ramp }),
        ],
    )
        .prop_map(|(t_start, len, kind)| Disturbance {
            t_start,
            t_end: t_start + len,
            kind,
        })
}

fn roundtrip<M: Message + PartialEq + std::fmt::Debug>(m: &M) {
    let bytes = encode(m).expect("encode");
    let v: Value = serde_json::from_slice(&bytes).expect("json");
    assert_eq!(v["schema"], json!(SCHEMA_VERSION));
    let back: M = decode(&bytes).expect("decode");
    // Bit-exact: shortest round-trip printing plus serde_json's
    // `float_roundtrip` parser (its default parser is off by an ulp at times).
    assert_eq!(&back, m);
    assert_eq!(encode(&back).expect("re-encode"), bytes);
    // The fast paths say what the checked ones say.
    let checked = encode_checked(m).expect("checked encode");
    assert_eq!(
        serde_json::from_slice::<Value>(&checked).unwrap(),
        v,
        "the same object, whatever the key order"
    );
    assert_eq!(&decode_checked::<M>(&bytes).expect("checked decode"), m);
    assert_eq!(&decode::<M>(&checked).expect("decode of the checked"), m);
    same_answer::<M>(&bytes);
    for broken in breakages(&v) {
        same_answer::<M>(broken.as_bytes());
    }
}

/// `decode` (fast path first) and `decode_checked` agree on `bytes`.
fn same_answer<M: Message + PartialEq + std::fmt::Debug>(bytes: &[u8]) {
    assert_eq!(
        decode::<M>(bytes),
        decode_checked::<M>(bytes),
        "on {}",
        String::from_utf8_lossy(bytes)
    );
}

/// Broken variants of a valid payload: each field missing, null, of another
/// type, repeated; an unknown field; the schema missing, moved, repeated,
/// of another version or type.
fn breakages(v: &Value) -> Vec<String> {
    let obj = v.as_object().unwrap();
    let mut out = Vec::new();
    let others = [
        json!(null),
        json!("x"),
        json!(-1),
        json!(1.5),
        json!([]),
        json!({}),
        json!(true),
    ];
    for k in obj.keys() {
        let mut w = obj.clone();
        w.remove(k);
        out.push(Value::Object(w).to_string());
        for o in &others {
            let mut w = obj.clone();
            w.insert(k.clone(), o.clone());
            out.push(Value::Object(w).to_string());
        }
        // Repeated (serde_json's map keeps one; the text has both).
        let text = Value::Object(obj.clone()).to_string();
        out.push(format!("{},\"{k}\":{}}}", &text[..text.len() - 1], obj[k]));
    }
    let mut w = obj.clone();
    w.insert("nope".into(), json!(0));
    out.push(Value::Object(w).to_string());
    for schema in [json!(1), json!(3), json!("2"), json!(2.0), json!(null)] {
        let mut w = obj.clone();
        w.insert("schema".into(), schema);
        out.push(Value::Object(w).to_string());
    }
    // The schema last, and twice.
    let mut w = obj.clone();
    w.remove("schema");
    let rest = Value::Object(w).to_string();
    out.push(format!("{},\"schema\":2}}", &rest[..rest.len() - 1]));
    out.push(format!(
        "{{\"schema\":2,{}",
        &Value::Object(obj.clone()).to_string()[1..]
    ));
    out.push(format!("{} ", Value::Object(obj.clone())));
    out.push(format!("{} x", Value::Object(obj.clone())));
    out
}

proptest! {
    #![proptest_config(cfg())]

    #[test]
    fn horizon_roundtrip(h in horizon()) { roundtrip(&h); }

    #[test]
    fn reference_roundtrip(t in num(), id in any::<u64>(), p in v3(), v in v3(), a in v3(),
                           q in v4(), w in v3(), dw in v3(), locked in any::<bool>(), t_cum in num()) {
        roundtrip(&Reference { t, horizon_id: id, position: p, velocity: v, acceleration: a,
                               quaternion_xyzw: q, angular_velocity: w,
                               angular_acceleration: dw, locked, t_cum });
    }

    #[test]
    fn lock_roundtrip(t in num(), id in any::<u64>(), locked in any::<bool>(), t_cum in 0.0..1e6f64) {
        roundtrip(&LockState { t, horizon_id: id, locked, t_cum });
    }

    #[test]
    fn ee_roundtrip(t in num(), p in v3(), v in v3(), a in v3(), q in v4(), w in v3(), dw in v3(),
                    f in proptest::option::of(v3())) {
        roundtrip(&EeState { t, position: p, velocity: v, acceleration: a, quaternion_xyzw: q,
                             angular_velocity: w, angular_acceleration: dw, estimated_force: f });
    }

    #[test]
    fn joint_state_roundtrip(js in joint_state()) { roundtrip(&js); }

    #[test]
    fn torque_roundtrip(t in num(), seq in any::<u64>(), tau in proptest::collection::vec(num(), 1..9)) {
        roundtrip(&TorqueCommand { t, seq, tau: tau.into() });
    }

    #[test]
    fn goal_roundtrip(target in v3(), duration in 1e-3..1e3f64, accepted in any::<bool>(),
                      id in any::<u64>(), reason in "[ -~]{0,40}", some in any::<bool>(),
                      timed in any::<bool>(), orientation in proptest::option::of(unit_quat())) {
        let g = Goal { target, duration: timed.then_some(duration), orientation };
        roundtrip(&g);
        roundtrip(&GoalReply { accepted, goal_id: id, reason, goal: some.then_some(g) });
        let chosen = Goal { duration: Some(duration), ..g };
        roundtrip(&ActiveGoal { goal_id: id, goal: chosen, t_accepted: duration });
    }

    #[test]
    fn disturbance_roundtrip(d in disturbance()) { roundtrip(&d); }

    #[test]
    fn clock_and_status_roundtrip(t in num(), ct in 0.0..1.0f64, i in 0..RunStatus::NAMES.len()) {
        roundtrip(&Clock { t });
        let status: RunStatus = serde_json::from_value(RunStatus::NAMES[i].into()).unwrap();
        roundtrip(&PlannerStatus { t, goal_id: 3, horizon_id: 4, status, locked: true,
                                   estimated_ct: ct, computation_time: ct, t_cum_used: t });
    }

    /// Replacing any one number of a valid horizon by NaN or infinity makes
    /// encode refuse it, naming exactly that element.
    #[test]
    fn encode_refuses_non_finite(h in horizon(), pick in any::<prop::sample::Index>(),
                                 bad in prop_oneof![Just(f64::NAN), Just(f64::INFINITY), Just(f64::NEG_INFINITY)]) {
        let mut h = h;
        let n = h.x.len() * (STATE_DIM + 1);
        let k = pick.index(n);
        let field = if k < h.x.len() {
            h.t[k] = bad;
            format!("t[{k}]")
        } else {
            let k = k - h.x.len();
            h.x[k / STATE_DIM][k % STATE_DIM] = bad;
            format!("x[{}][{}]", k / STATE_DIM, k % STATE_DIM)
        };
        prop_assert_eq!(encode(&h), Err(CodecError::NonFinite { field }));
    }
}

fn ee_json() -> Value {
    json!({"schema": 2, "t": 0.5, "position": [0.1, 0.2, 0.3], "velocity": [0, 0, 0],
           "acceleration": [0, 0, 0], "quaternion_xyzw": [0, 0, 0, 1],
           "angular_velocity": [0, 0, 0], "angular_acceleration": [0, 0, 0]})
}

fn dec_ee(v: &Value) -> Result<EeState, CodecError> {
    decode::<EeState>(v.to_string().as_bytes())
}

#[test]
fn accepts_hand_written_payload() {
    let e = dec_ee(&ee_json()).unwrap();
    assert_eq!(e.position, [0.1, 0.2, 0.3]);
    assert_eq!(e.quaternion_xyzw[3], 1.0);
    // An EE state from a peer without an observer has no estimated force.
    assert_eq!(e.estimated_force, None);
}

/// The observer's force is optional on the wire (older peers neither send
/// nor expect it) and checked like every other vector when present.
#[test]
fn estimated_force_is_optional_and_checked() {
    let mut v = ee_json();
    v["estimated_force"] = json!([1.5, -2.0, 0.25]);
    assert_eq!(dec_ee(&v).unwrap().estimated_force, Some([1.5, -2.0, 0.25]));
    v["estimated_force"] = json!(null);
    assert_eq!(dec_ee(&v).unwrap().estimated_force, None);
    v["estimated_force"] = json!([1.0, 2.0]);
    assert_eq!(
        dec_ee(&v),
        Err(CodecError::WrongSize {
            field: "estimated_force".into(),
            expected: 3,
            found: 2
        })
    );
    let mut e = dec_ee(&ee_json()).unwrap();
    let text = String::from_utf8(encode(&e).unwrap()).unwrap();
    assert!(
        !text.contains("estimated_force"),
        "absent when None: {text}"
    );
    e.estimated_force = Some([f64::NAN, 0.0, 0.0]);
    assert_eq!(
        encode(&e),
        Err(CodecError::NonFinite {
            field: "estimated_force[0]".into()
        })
    );
}

#[test]
fn rejects_schema_problems() {
    let mut v = ee_json();
    v.as_object_mut().unwrap().remove("schema");
    assert_eq!(dec_ee(&v), Err(CodecError::MissingSchema));
    v["schema"] = json!(1);
    assert_eq!(
        dec_ee(&v),
        Err(CodecError::UnsupportedSchema { found: "1".into() })
    );
    v["schema"] = json!("2");
    assert_eq!(
        dec_ee(&v),
        Err(CodecError::UnsupportedSchema {
            found: "\"2\"".into()
        })
    );
}

#[test]
fn rejects_shape_problems_naming_the_field() {
    let mut v = ee_json();
    v["position"] = json!([0.1, 0.2]);
    assert_eq!(
        dec_ee(&v),
        Err(CodecError::WrongSize {
            field: "position".into(),
            expected: 3,
            found: 2
        })
    );
    let mut v = ee_json();
    v["velocity"][1] = Value::Null;
    assert_eq!(
        dec_ee(&v),
        Err(CodecError::NonFinite {
            field: "velocity[1]".into()
        })
    );
    let mut v = ee_json();
    v["t"] = Value::Null;
    assert_eq!(dec_ee(&v), Err(CodecError::NonFinite { field: "t".into() }));
    let mut v = ee_json();
    v["t"] = json!("soon");
    assert!(matches!(dec_ee(&v), Err(CodecError::WrongType { field, .. }) if field == "t"));
    let mut v = ee_json();
    v.as_object_mut().unwrap().remove("acceleration");
    assert_eq!(
        dec_ee(&v),
        Err(CodecError::Missing {
            field: "acceleration".into()
        })
    );
    let mut v = ee_json();
    v["extra"] = json!(1);
    assert_eq!(
        dec_ee(&v),
        Err(CodecError::Unknown {
            field: "extra".into()
        })
    );
}

#[test]
fn rejects_python_nan_tokens() {
    let text = r#"{"schema": 2, "t": NaN, "position": [0,0,0], "velocity": [0,0,0],
                   "acceleration": [0,0,0], "quaternion_xyzw": [0,0,0,1],
                   "angular_velocity": [0,0,0], "angular_acceleration": [0,0,0]}"#;
    assert!(matches!(
        decode::<EeState>(text.as_bytes()),
        Err(CodecError::NonFiniteToken(_))
    ));
    let text = r#"{"schema": 2, "t": -Infinity}"#;
    assert!(matches!(
        decode::<Clock>(text.as_bytes()),
        Err(CodecError::NonFiniteToken(_))
    ));
}

#[test]
fn rejects_garbage() {
    assert!(matches!(
        decode::<Clock>(b"\xff\xfe"),
        Err(CodecError::Json(_))
    ));
    assert!(matches!(decode::<Clock>(b""), Err(CodecError::Json(_))));
    assert_eq!(decode::<Clock>(b"[1]"), Err(CodecError::NotObject));
    assert_eq!(decode::<Clock>(b"1.0"), Err(CodecError::NotObject));
}

#[test]
fn rejects_inconsistent_horizons() {
    let h = json!({"schema": 2, "id": 1, "goal_id": 1, "kind": "plan", "t": [0.0, 0.1],
                   "x": [[0,0,0,0,0,0,0,0,0]]});
    assert_eq!(
        decode::<Horizon>(h.to_string().as_bytes()),
        Err(CodecError::WrongSize {
            field: "x".into(),
            expected: 2,
            found: 1
        })
    );
    let mut h2 = h.clone();
    h2["x"] = json!([[0, 0, 0, 0, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0, 0, 0]]);
    assert_eq!(
        decode::<Horizon>(h2.to_string().as_bytes()),
        Err(CodecError::WrongSize {
            field: "x[1]".into(),
            expected: 9,
            found: 8
        })
    );
    let mut h3 = h.clone();
    h3["t"] = json!([0.1, 0.1]);
    h3["x"] = json!([[0, 0, 0, 0, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0, 0, 0, 0]]);
    assert!(matches!(decode::<Horizon>(h3.to_string().as_bytes()),
        Err(CodecError::Invalid { field, .. }) if field == "t[1]"));
    let mut h4 = h3.clone();
    h4["t"] = json!([0.0, 0.1]);
    h4["kind"] = json!("panic");
    assert!(matches!(decode::<Horizon>(h4.to_string().as_bytes()),
        Err(CodecError::Invalid { field, .. }) if field == "kind"));
    h4["kind"] = json!("hold");
    assert!(decode::<Horizon>(h4.to_string().as_bytes()).is_ok());
    // A rotation plan: as many states as times, a unit origin.
    let mut h5 = h4.clone();
    h5["rotation"] = json!({"origin_xyzw": [0, 0, 0, 1], "x": [[0, 0, 0, 0, 0, 0, 0, 0, 0]]});
    assert_eq!(
        decode::<Horizon>(h5.to_string().as_bytes()),
        Err(CodecError::WrongSize {
            field: "rotation.x".into(),
            expected: 2,
            found: 1
        })
    );
    h5["rotation"]["x"] = h4["x"].clone();
    assert!(decode::<Horizon>(h5.to_string().as_bytes())
        .unwrap()
        .rotation
        .is_some());
    h5["rotation"]["origin_xyzw"] = json!([0, 0, 0, 2]);
    assert!(matches!(decode::<Horizon>(h5.to_string().as_bytes()),
        Err(CodecError::Invalid { field, .. }) if field == "rotation.origin_xyzw"));
    h5["rotation"] = Value::Null;
    assert!(decode::<Horizon>(h5.to_string().as_bytes())
        .unwrap()
        .rotation
        .is_none());
}

#[test]
fn rejects_bad_goals_and_disturbances() {
    let g = json!({"schema": 2, "target": [0.4, 0.0, 0.5], "duration": -1.0});
    assert!(matches!(decode::<Goal>(g.to_string().as_bytes()),
        Err(CodecError::Invalid { field, .. }) if field == "duration"));
    // Without a duration (null or absent): as soon as the limits allow.
    for g in [
        json!({"schema": 2, "target": [0.4, 0.0, 0.5], "duration": null}),
        json!({"schema": 2, "target": [0.4, 0.0, 0.5]}),
    ] {
        let goal = decode::<Goal>(g.to_string().as_bytes()).unwrap();
        assert_eq!(goal.duration, None);
        assert_eq!(goal.orientation, None);
    }
    let g = json!({"schema": 2, "target": [0.4, 0.0, 0.5], "orientation": [0, 0, 0.6, 0.8]});
    assert!(decode::<Goal>(g.to_string().as_bytes())
        .unwrap()
        .orientation
        .is_some());
    let g = json!({"schema": 2, "target": [0.4, 0.0, 0.5], "orientation": [0, 0, 0, 0]});
    assert!(matches!(decode::<Goal>(g.to_string().as_bytes()),
        Err(CodecError::Invalid { field, .. }) if field == "orientation"));
    // An active goal always has its chosen duration.
    let a = json!({"schema": 2, "goal_id": 1, "t_accepted": 0.0, "goal": {"target": [0, 0, 0]}});
    assert!(matches!(decode::<ActiveGoal>(a.to_string().as_bytes()),
        Err(CodecError::Invalid { field, .. }) if field == "goal.duration"));
    let d = json!({"schema": 2, "t_start": 2.0, "t_end": 10.5,
                   "kind": {"hold": {"stiffness": 5000.0, "damping": 100.0}}});
    let dist = decode::<Disturbance>(d.to_string().as_bytes()).unwrap();
    assert_eq!(dist.kind, DisturbanceKind::hold(5000.0, 100.0));
    // Holding the orientation too; a negative rotational stiffness is refused.
    let mut dr = d.clone();
    dr["kind"]["hold"]["rot_stiffness"] = json!(50.0);
    dr["kind"]["hold"]["rot_damping"] = Value::Null;
    assert_eq!(
        decode::<Disturbance>(dr.to_string().as_bytes())
            .unwrap()
            .kind,
        DisturbanceKind::Hold {
            stiffness: 5000.0,
            damping: 100.0,
            rot_stiffness: Some(50.0),
            rot_damping: None
        }
    );
    dr["kind"]["hold"]["rot_stiffness"] = json!(-1.0);
    assert!(matches!(decode::<Disturbance>(dr.to_string().as_bytes()),
        Err(CodecError::Invalid { field, .. }) if field == "kind.hold.rot_stiffness"));
    let mut d2 = d.clone();
    d2["kind"] = json!({"push": {"force": [1, 2], "ramp": 0.0}});
    assert_eq!(
        decode::<Disturbance>(d2.to_string().as_bytes()),
        Err(CodecError::WrongSize {
            field: "kind.push.force".into(),
            expected: 3,
            found: 2
        })
    );
    d2["kind"] = json!({"shove": {}});
    assert!(matches!(decode::<Disturbance>(d2.to_string().as_bytes()),
        Err(CodecError::Invalid { field, .. }) if field == "kind"));
    let mut d3 = d.clone();
    d3["t_end"] = json!(1.0);
    assert!(matches!(decode::<Disturbance>(d3.to_string().as_bytes()),
        Err(CodecError::Invalid { field, .. }) if field == "t_end"));
}

#[test]
fn rejects_ragged_joint_states() {
    let js = json!({"schema": 2, "t": 0.0, "seq": 0, "q": [0, 0, 0], "qd": [0, 0],
                    "tau": [], "interaction_force": [0, 0, 0], "interaction_torque": [0, 0, 0]});
    assert_eq!(
        decode::<JointState>(js.to_string().as_bytes()),
        Err(CodecError::WrongSize {
            field: "qd".into(),
            expected: 3,
            found: 2
        })
    );
    let mut ok = js.clone();
    ok["qd"] = json!([0, 0, 0]);
    assert!(decode::<JointState>(ok.to_string().as_bytes()).is_ok());
    ok["seq"] = json!(-1);
    assert!(matches!(decode::<JointState>(ok.to_string().as_bytes()),
        Err(CodecError::WrongType { field, .. }) if field == "seq"));
}

/// The published description agrees with what the codec does: every field
/// the codec writes is in the schema and every required field is written.
#[test]
fn description_matches_encoding() {
    let ee = EeState::at_rest(0.0, [0.0; 3]);
    let v: Value = serde_json::from_slice(&encode(&ee).unwrap()).unwrap();
    let schema = json_schema::<EeState>();
    let props = schema["properties"].as_object().unwrap();
    let written: Vec<&String> = v.as_object().unwrap().keys().collect();
    for k in &written {
        assert!(props.contains_key(*k), "{k} not described");
    }
    for r in schema["required"].as_array().unwrap() {
        assert!(v.get(r.as_str().unwrap()).is_some(), "{r} not written");
    }
    assert_eq!(message_schemas().len(), 13);
}
