#![allow(clippy::unwrap_used)] // tests: a panic is the failure report
use super::*;
use dtp_interfaces::{HorizonKind, STATE_DIM};
use proptest::prelude::*;

/// A horizon moving along X at constant speed `v` from `x0` over [t0, t0 + T].
fn ramp(id: u64, t0: f64, big_t: f64, x0: f64, v: f64) -> Horizon {
    let n = 11;
    let t: Vec<f64> = (0..=n).map(|i| t0 + big_t * i as f64 / n as f64).collect();
    let x = t
        .iter()
        .map(|&ti| {
            let mut s = [0.0; STATE_DIM];
            s[0] = x0 + v * (ti - t0);
            s[1] = v;
            s
        })
        .collect();
    Horizon {
        id,
        goal_id: 1,
        kind: HorizonKind::Plan,
        t,
        x,
        rotation: None,
    }
}

fn ee(t: f64, p: [f64; 3]) -> EeState {
    ee_q(t, p, [0.0, 0.0, 0.0, 1.0])
}

fn ee_q(t: f64, p: [f64; 3], q: [f64; 4]) -> EeState {
    EeState {
        t,
        position: p,
        velocity: [0.0; 3],
        acceleration: [0.0; 3],
        quaternion_xyzw: q,
        angular_velocity: [0.0; 3],
        angular_acceleration: [0.0; 3],
        estimated_force: None,
    }
}

#[test]
fn interpolation_is_linear_between_nodes_and_clamped_outside() {
    let t = [1.0, 2.0, 4.0];
    let mut x = [[0.0; STATE_DIM]; 3];
    x[0][0] = 0.0;
    x[1][0] = 1.0;
    x[2][0] = 5.0;
    x[1][4] = -2.0;
    assert_eq!(interpolate(&t, &x, 0.5)[0], 0.0);
    assert_eq!(interpolate(&t, &x, 1.0)[0], 0.0);
    assert!((interpolate(&t, &x, 1.25)[0] - 0.25).abs() < 1e-15);
    assert!((interpolate(&t, &x, 1.5)[4] + 1.0).abs() < 1e-15);
    assert_eq!(interpolate(&t, &x, 2.0)[0], 1.0);
    assert!((interpolate(&t, &x, 3.0)[0] - 3.0).abs() < 1e-15);
    assert_eq!(interpolate(&t, &x, 4.0)[0], 5.0);
    assert_eq!(interpolate(&t, &x, 99.0)[0], 5.0);
}

#[test]
fn before_the_first_horizon_the_reference_holds_the_first_measured_position() {
    let mut s = Selector::new(&SelectorConfig::default(), 12).unwrap();
    let r = s.step(0.0, &ee(0.0, [0.1, 0.2, 0.3]));
    assert_eq!(r.position, [0.1, 0.2, 0.3]);
    let r = s.step(0.1, &ee(0.1, [0.5, 0.5, 0.5]));
    assert_eq!(r.position, [0.1, 0.2, 0.3]);
    assert_eq!(r.horizon_id, 0);
    assert!(!r.locked);
}

#[test]
fn locks_when_the_end_effector_is_held_and_accounts_locked_time() {
    let cfg = SelectorConfig {
        d_max: 0.05,
        locking: true,
        ..SelectorConfig::default()
    };
    let mut s = Selector::new(&cfg, 12).unwrap();
    let dt = 1.0 / 320.0;
    s.set_horizon(&ramp(1, 0.0, 10.0, 0.0, 0.1)).unwrap();
    // The end-effector never moves from 0: the reference runs ahead until it is
    // d_max away, i.e. after 0.5 s, then waits there.
    let mut locked_ticks = 0u32;
    let mut first_lock = None;
    let mut prev: Option<Reference> = None;
    for k in 0..=640 {
        let t = k as f64 * dt;
        let r = s.step(t, &ee(t, [0.0; 3]));
        if r.locked {
            locked_ticks += 1;
            first_lock.get_or_insert(t);
            let p = prev.unwrap().position;
            assert_eq!(r.position, p, "the locked reference stands still");
            assert_eq!(r.velocity, [0.0; 3]);
        } else {
            assert!(r.position[0] < 0.05 + 1e-12);
        }
        assert!((r.t_cum - locked_ticks as f64 * dt).abs() < 1e-12);
        prev = Some(r);
    }
    // Rounding of t − t_cum may let a tick at exactly d_max through; the
    // reference never gets further than d_max from the held end-effector.
    assert!(locked_ticks as f64 >= (2.0 - 0.5) / dt - 3.0);
    let first_lock = first_lock.unwrap();
    assert!(
        (first_lock - 0.5).abs() <= dt + 1e-12,
        "locked at {first_lock}"
    );
    // Lock state reports the same t_cum for this horizon.
    let ls = s.lock_state();
    assert!(ls.locked);
    assert_eq!(ls.horizon_id, 1);
    assert!((ls.t_cum - locked_ticks as f64 * dt).abs() < 1e-12);
}

#[test]
fn on_release_the_reference_resumes_continuously_from_where_it_waited() {
    let mut s = Selector::new(&SelectorConfig::default(), 12).unwrap();
    let dt = 1.0 / 320.0;
    s.set_horizon(&ramp(1, 0.0, 10.0, 0.0, 0.1)).unwrap();
    let mut prev: Option<Reference> = None;
    let mut max_step: f64 = 0.0;
    for k in 0..=1280 {
        let t = k as f64 * dt;
        // Held at 0 until t = 2 s, then it catches up with the reference.
        let p = if t < 2.0 {
            0.0
        } else {
            prev.map_or(0.0, |r| r.position[0])
        };
        let r = s.step(t, &ee(t, [p, 0.0, 0.0]));
        if let Some(pr) = prev {
            max_step = max_step.max((r.position[0] - pr.position[0]).abs());
        }
        prev = Some(r);
    }
    let r = prev.unwrap();
    assert!(!r.locked);
    // Locked from ~0.5 s to 2 s: the reference lags the horizon by t_cum ≈ 1.5 s.
    assert!((r.t_cum - 1.5).abs() < 2.0 * dt, "t_cum {}", r.t_cum);
    assert!((r.position[0] - 0.1 * (4.0 - r.t_cum)).abs() < 1e-9);
    assert!(
        max_step <= 0.1 * dt + 1e-12,
        "reference jumped by {max_step}"
    );
}

#[test]
fn a_newer_horizon_restarts_t_cum_and_an_older_one_is_ignored() {
    let mut s = Selector::new(&SelectorConfig::default(), 12).unwrap();
    s.set_horizon(&ramp(2, 0.0, 10.0, 0.0, 0.1)).unwrap();
    for k in 0..200 {
        let t = k as f64 * 0.01;
        s.step(t, &ee(t, [0.0; 3]));
    }
    assert!(s.lock_state().t_cum > 1.0);
    assert!(!s.set_horizon(&ramp(1, 0.0, 10.0, 0.0, 0.1)).unwrap());
    assert_eq!(s.lock_state().horizon_id, 2);
    assert!(s.set_horizon(&ramp(3, 2.0, 8.0, 0.0, 0.1)).unwrap());
    assert_eq!(s.lock_state().t_cum, 0.0);
    assert_eq!(s.lock_state().horizon_id, 3);
}

#[test]
fn locking_disabled_never_locks() {
    let cfg = SelectorConfig {
        d_max: 0.05,
        locking: false,
        ..SelectorConfig::default()
    };
    let mut s = Selector::new(&cfg, 12).unwrap();
    s.set_horizon(&ramp(1, 0.0, 10.0, 0.0, 0.1)).unwrap();
    let r = s.step(5.0, &ee(5.0, [0.0; 3]));
    assert!(!r.locked);
    assert!((r.position[0] - 0.5).abs() < 1e-12);
}

#[test]
fn malformed_horizons_are_rejected_and_do_not_replace_the_current_one() {
    let mut s = Selector::new(&SelectorConfig::default(), 12).unwrap();
    s.set_horizon(&ramp(1, 0.0, 10.0, 0.0, 0.1)).unwrap();
    let mut h = ramp(2, 0.0, 10.0, 0.0, 0.1);
    h.t[3] = h.t[2];
    assert!(s.set_horizon(&h).is_err());
    let mut h = ramp(3, 0.0, 10.0, 0.0, 0.1);
    h.x[4][0] = f64::NAN;
    assert!(s.set_horizon(&h).is_err());
    let mut h = ramp(4, 0.0, 10.0, 0.0, 0.1);
    h.x.pop();
    assert!(s.set_horizon(&h).is_err());
    let mut h = ramp(5, 0.0, 10.0, 0.0, 0.1);
    h.t.extend([11.0, 12.0]);
    h.x.extend([[0.0; STATE_DIM]; 2]);
    assert!(matches!(
        s.set_horizon(&h),
        Err(SelectorError::HorizonTooLong { .. })
    ));
    assert_eq!(s.lock_state().horizon_id, 1);
    assert!(Selector::new(
        &SelectorConfig {
            d_max: 0.0,
            ..SelectorConfig::default()
        },
        12
    )
    .is_err());
}

/// A horizon at rest at the origin that rotates about Z at `w` rad/s from
/// `origin` over [t0, t0 + T].
fn spin(id: u64, t0: f64, big_t: f64, w: f64, origin: [f64; 4]) -> Horizon {
    let mut h = ramp(id, t0, big_t, 0.0, 0.0);
    let x =
        h.t.iter()
            .map(|&ti| {
                let mut s = [0.0; STATE_DIM];
                s[6] = w * (ti - t0);
                s[7] = w;
                s
            })
            .collect();
    h.rotation = Some(dtp_interfaces::RotationPlan {
        origin_xyzw: origin,
        x,
    });
    h
}

#[test]
fn the_reference_orientation_follows_the_rotation_plan() {
    use dtp_interfaces::rotation::{angle_between, exp, mul};
    let origin = exp(&[0.3, -0.2, 0.1]);
    let mut s = Selector::new(&SelectorConfig::default(), 12).unwrap();
    // Before a rotation plan: the first measured orientation is held.
    let r = s.step(0.0, &ee_q(0.0, [0.0; 3], origin));
    assert_eq!(r.quaternion_xyzw, origin);
    s.set_horizon(&spin(1, 0.0, 2.0, 0.5, origin)).unwrap();
    for k in 1..=100 {
        let t = k as f64 * 0.01;
        // The end-effector follows exactly: never locked.
        let want = mul(&exp(&[0.0, 0.0, 0.5 * t]), &origin);
        let r = s.step(t, &ee_q(t, [0.0; 3], want));
        assert!(!r.locked);
        assert!(angle_between(&r.quaternion_xyzw, &want) < 1e-12);
        assert!((r.angular_velocity[2] - 0.5).abs() < 1e-12);
        assert!(r.angular_velocity[0].abs() + r.angular_velocity[1].abs() < 1e-12);
    }
    // A horizon without a rotation plan keeps the orientation reached.
    let reached = s.last_reference().unwrap().quaternion_xyzw;
    s.set_horizon(&ramp(2, 1.0, 2.0, 0.0, 0.0)).unwrap();
    let r = s.step(1.5, &ee_q(1.5, [0.0; 3], reached));
    assert_eq!(r.quaternion_xyzw, reached);
    assert_eq!(r.angular_velocity, [0.0; 3]);
}

#[test]
fn locks_when_the_orientation_error_reaches_theta_max() {
    use dtp_interfaces::rotation::{angle_between, exp, mul};
    let origin = [0.0, 0.0, 0.0, 1.0];
    let cfg = SelectorConfig {
        theta_max: 0.1,
        ..SelectorConfig::default()
    };
    let mut s = Selector::new(&cfg, 12).unwrap();
    s.set_horizon(&spin(1, 0.0, 10.0, 0.2, origin)).unwrap();
    let dt = 1.0 / 320.0;
    let mut first = None;
    let mut locked = 0u32;
    let mut prev: Option<Reference> = None;
    for k in 0..=640 {
        let t = k as f64 * dt;
        // Held at the origin orientation, the position on the plan.
        let r = s.step(t, &ee_q(t, [0.0; 3], origin));
        let err = angle_between(&r.quaternion_xyzw, &origin);
        if r.locked {
            locked += 1;
            first.get_or_insert(t);
            assert_eq!(r.quaternion_xyzw, prev.unwrap().quaternion_xyzw);
            assert_eq!(r.angular_velocity, [0.0; 3]);
        } else {
            assert!(err < 0.1 + 1e-12, "unlocked {err} rad away at {t}");
        }
        assert!((r.t_cum - locked as f64 * dt).abs() < 1e-12);
        prev = Some(r);
    }
    // 0.1 rad at 0.2 rad/s: after 0.5 s, as d_max for positions.
    let first = first.unwrap();
    assert!((first - 0.5).abs() <= dt + 1e-12, "locked at {first}");
    assert!(s.lock_state().locked);
    // Release: the orientation catches up, the lock ends, time resumes.
    let q = prev.unwrap().quaternion_xyzw;
    let r = s.step(2.0 + dt, &ee_q(2.0 + dt, [0.0; 3], q));
    assert!(!r.locked);
    let want = mul(&exp(&[0.0, 0.0, 0.2 * (2.0 + dt - r.t_cum)]), &origin);
    assert!(angle_between(&r.quaternion_xyzw, &want) < 1e-12);
}

#[test]
fn thresholds_follow_from_forces_by_eq_22() {
    let k = [900.0, 900.0, 900.0, 150.0, 150.0, 150.0];
    // Isotropic K: d_max = F_max / K, theta_max = tau_max / K_rot.
    let p = SelectorParams {
        f_max: Some(45.0),
        tau_max: Some(15.0),
        ..SelectorParams::default()
    };
    let c = p.resolve(&k).unwrap();
    assert!((c.d_max - 0.05).abs() < 1e-15, "{}", c.d_max);
    assert!((c.theta_max - 0.1).abs() < 1e-15);
    // Anisotropic: √3 F / ‖K‖.
    let c = p.resolve(&[100.0, 200.0, 200.0, 1.0, 2.0, 2.0]).unwrap();
    assert!((c.d_max - 3f64.sqrt() * 45.0 / 300.0).abs() < 1e-15);
    assert!((c.theta_max - 3f64.sqrt() * 15.0 / 3.0).abs() < 1e-15);
    // Defaults and explicit values.
    assert_eq!(
        SelectorParams::default().resolve(&k).unwrap(),
        SelectorConfig::default()
    );
    let c = SelectorConfig {
        d_max: 0.02,
        theta_max: 0.3,
        locking: false,
        trigger: Trigger::Either,
        f_contact: 20.0,
        f_release: 5.0,
    };
    assert_eq!(SelectorParams::from_config(&c).resolve(&k).unwrap(), c);
    // Both of a pair: a clear error naming both.
    let e = SelectorParams {
        d_max: Some(0.05),
        f_max: Some(45.0),
        ..SelectorParams::default()
    }
    .resolve(&k)
    .unwrap_err();
    assert_eq!(
        e,
        SelectorError::BothGiven {
            field: "d_max",
            alternative: "f_max"
        }
    );
    assert!(e.to_string().contains("d_max and f_max are both given"));
    let e = SelectorParams {
        theta_max: Some(0.1),
        tau_max: Some(1.0),
        ..SelectorParams::default()
    }
    .resolve(&k)
    .unwrap_err();
    assert!(matches!(
        e,
        SelectorError::BothGiven {
            field: "theta_max",
            ..
        }
    ));
    let e = SelectorParams {
        f_max: Some(-1.0),
        ..SelectorParams::default()
    }
    .resolve(&k)
    .unwrap_err();
    assert!(matches!(
        e,
        SelectorError::NotPositive { field: "f_max", .. }
    ));
    // Serde: a file may give either.
    let p: SelectorParams = serde_json::from_str(r#"{"f_max": 30}"#).unwrap();
    assert!((p.resolve(&k).unwrap().d_max - 30.0 / 900.0).abs() < 1e-15);
}

// ------------------------------------------------ the contact trigger

fn ee_f(t: f64, p: [f64; 3], f: Option<[f64; 3]>) -> EeState {
    EeState {
        estimated_force: f,
        ..ee(t, p)
    }
}

fn trigger_cfg(trigger: Trigger) -> SelectorConfig {
    SelectorConfig {
        trigger,
        f_contact: 10.0,
        f_release: 6.0,
        ..SelectorConfig::default()
    }
}

/// Contact locks from the tick the estimate reaches f_contact, stays locked
/// down to f_release (hysteresis) and unlocks below it; the distance rule
/// is off, and the reference stands still while locked.
#[test]
fn contact_trigger_locks_with_hysteresis_on_the_estimated_force() {
    let mut s = Selector::new(&trigger_cfg(Trigger::Contact), 12).unwrap();
    s.set_horizon(&ramp(1, 0.0, 10.0, 0.0, 0.1)).unwrap();
    let dt = 1.0 / 320.0;
    // Force profile (N along -x) and whether the tick must be locked.
    let profile = [
        (0.0, false),
        (9.99, false),
        (10.0, true), // reaches f_contact
        (8.0, true),  // between the thresholds: still in contact
        (6.0, true),  // at f_release: still in contact
        (5.99, false),
        (9.0, false), // between the thresholds from below: no contact
        (12.0, true),
    ];
    let mut prev: Option<Reference> = None;
    for (k, &(f, want)) in profile.iter().enumerate() {
        let t = k as f64 * dt;
        // The arm stays on the reference's path: the distance never locks.
        let p = [0.1 * t, 0.0, 0.0];
        let r = s.step(t, &ee_f(t, p, Some([-f, 0.0, 0.0])));
        assert_eq!(r.locked, want, "tick {k}, force {f}");
        assert_eq!(s.in_contact(), want);
        if want {
            let p0 = prev.unwrap().position;
            assert_eq!(r.position, p0, "locked: the reference stands still");
            assert_eq!(r.velocity, [0.0; 3]);
        }
        prev = Some(r);
    }
    // Contact only: 10 cm from the reference with no force is not locked.
    let t = profile.len() as f64 * dt;
    let r = s.step(t, &ee_f(t, [-0.1, 0.0, 0.0], Some([0.0; 3])));
    assert!(!r.locked);
    // No estimate on the EE state is no contact.
    let mut s = Selector::new(&trigger_cfg(Trigger::Contact), 12).unwrap();
    s.set_horizon(&ramp(1, 0.0, 10.0, 0.0, 0.1)).unwrap();
    assert!(!s.step(0.0, &ee_f(0.0, [0.0; 3], None)).locked);
}

/// `distance` ignores the estimate; `either` locks on either rule.
#[test]
fn distance_ignores_the_force_and_either_combines_the_rules() {
    let dt = 1.0 / 320.0;
    let run = |trigger: Trigger, far: bool, force: f64| {
        let mut s = Selector::new(&trigger_cfg(trigger), 12).unwrap();
        s.set_horizon(&ramp(1, 0.0, 10.0, 0.0, 0.1)).unwrap();
        s.step(0.0, &ee_f(0.0, [0.0; 3], Some([0.0; 3])));
        let x = if far { -0.06 } else { 0.0 };
        s.step(dt, &ee_f(dt, [x, 0.0, 0.0], Some([0.0, force, 0.0])))
            .locked
    };
    for (trigger, far, force, want) in [
        (Trigger::Distance, false, 50.0, false),
        (Trigger::Distance, true, 0.0, true),
        (Trigger::Contact, true, 0.0, false),
        (Trigger::Contact, false, 50.0, true),
        (Trigger::Either, false, 0.0, false),
        (Trigger::Either, true, 0.0, true),
        (Trigger::Either, false, 50.0, true),
    ] {
        assert_eq!(
            run(trigger, far, force),
            want,
            "{trigger:?} far {far} force {force}"
        );
    }
    // Locking off (the baseline) never locks, whatever the trigger.
    let mut s = Selector::new(
        &SelectorConfig {
            locking: false,
            ..trigger_cfg(Trigger::Either)
        },
        12,
    )
    .unwrap();
    s.set_horizon(&ramp(1, 0.0, 10.0, 0.0, 0.1)).unwrap();
    assert!(
        !s.step(0.0, &ee_f(0.0, [-0.2, 0.0, 0.0], Some([99.0; 3])))
            .locked
    );
}

#[test]
fn contact_thresholds_resolve_and_are_checked() {
    let k = [900.0, 900.0, 900.0, 150.0, 150.0, 150.0];
    let p: SelectorParams =
        serde_json::from_str(r#"{"trigger": "either", "f_contact": 20}"#).unwrap();
    let c = p.resolve(&k).unwrap();
    assert_eq!(c.trigger, Trigger::Either);
    assert_eq!(c.f_contact, 20.0);
    assert!((c.f_release - DEFAULT_RELEASE_FRACTION * 20.0).abs() < 1e-15);
    let d = SelectorParams::default().resolve(&k).unwrap();
    assert_eq!(d.trigger, Trigger::Distance);
    for (fc, fr) in [(20.0, Some(25.0)), (20.0, Some(0.0)), (-1.0, None)] {
        let p = SelectorParams {
            f_contact: fc,
            f_release: fr,
            ..SelectorParams::default()
        };
        assert!(p.resolve(&k).is_err(), "f_contact {fc}, f_release {fr:?}");
    }
    assert!(serde_json::from_str::<SelectorParams>(r#"{"trigger": "force"}"#).is_err());
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, rng_seed: proptest::test_runner::RngSeed::Fixed(0x5e1ec7), ..ProptestConfig::default() })]

    /// Whatever the end-effector does, the reference never jumps by more than
    /// the horizon's speed times the tick, and two selectors fed the same
    /// inputs give bit-identical outputs.
    #[test]
    fn reference_is_continuous_and_deterministic(
        path in proptest::collection::vec(-0.2f64..0.4, 400),
        v in 0.01f64..0.2,
    ) {
        let dt = 1.0 / 320.0;
        let mut a = Selector::new(&SelectorConfig::default(), 12).unwrap();
        let mut b = Selector::new(&SelectorConfig::default(), 12).unwrap();
        let h = ramp(1, 0.0, 2.0, 0.0, v);
        a.set_horizon(&h).unwrap();
        b.set_horizon(&h).unwrap();
        let mut prev: Option<Reference> = None;
        for (k, &p) in path.iter().enumerate() {
            let t = k as f64 * dt;
            let ra = a.step(t, &ee(t, [p, 0.0, 0.0]));
            let rb = b.step(t, &ee(t, [p, 0.0, 0.0]));
            prop_assert_eq!(ra, rb);
            if let Some(pr) = prev {
                prop_assert!((ra.position[0] - pr.position[0]).abs() <= v * dt + 1e-12);
                prop_assert!(ra.t_cum >= pr.t_cum);
            }
            prop_assert!(ra.t_cum <= t + 1e-12);
            prev = Some(ra);
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, rng_seed: proptest::test_runner::RngSeed::Fixed(0x1b0c5), ..ProptestConfig::default() })]

    /// Between a horizon's samples the reference stays inside the box
    /// limits its samples keep (the planner checks them at the samples
    /// only): each component is a convex combination of two samples'. A
    /// higher-order interpolation (a spline through the samples) would
    /// overshoot, and this fails. The arm is on the horizon, so nothing
    /// locks.
    #[test]
    fn the_reference_between_samples_keeps_the_samples_bounds(
        raw in proptest::collection::vec(-1.0f64..1.0, 12 * STATE_DIM),
        gaps in proptest::collection::vec(0.01f64..0.4, 11),
        ticks in proptest::collection::vec(0.0f64..1.0, 200),
    ) {
        // |v| ≤ 0.2 m/s, |a| ≤ 5 m/s² and |p| ≤ 0.8 m at every sample.
        let lim = |c: usize| [0.8, 0.2, 5.0][c % 3];
        let mut t = vec![0.0];
        for g in &gaps {
            t.push(t.last().unwrap() + g);
        }
        let x: Vec<CartState> = raw
            .chunks(STATE_DIM)
            .map(|c| core::array::from_fn(|i| c[i] * lim(i)))
            .collect();
        let h = Horizon { id: 1, goal_id: 1, kind: HorizonKind::Plan, t: t.clone(), x, rotation: None };
        let mut sel = Selector::new(&SelectorConfig::default(), 12).unwrap();
        sel.set_horizon(&h).unwrap();
        let mut times: Vec<f64> = ticks.iter().map(|u| u * t[11]).collect();
        times.sort_by(f64::total_cmp);
        for tk in times {
            // The arm is where the horizon is (the samples may be far apart).
            let xi = interpolate(&h.t, &h.x, tk);
            let r = sel.step(tk, &ee(tk, [xi[0], xi[3], xi[6]]));
            prop_assert!(!r.locked && r.t_cum == 0.0, "{r:?}");
            for i in 0..3 {
                prop_assert!(r.position[i].abs() <= lim(0) * (1.0 + 1e-12), "{r:?}");
                prop_assert!(r.velocity[i].abs() <= lim(1) * (1.0 + 1e-12), "{r:?}");
                prop_assert!(r.acceleration[i].abs() <= lim(2) * (1.0 + 1e-12), "{r:?}");
            }
        }
    }
}

/// A horizon that is already out of reach when adopted (e.g. picked up by a
/// restarted selector while the arm was held): the reference does not jump
/// to where the horizon is now but waits at its start x_{k,0}, and the time
/// since t_{k,0} is locked time; once the arm is there, it follows on.
#[test]
fn a_horizon_out_of_reach_on_its_first_tick_waits_at_its_start() {
    let mut s = Selector::new(&SelectorConfig::default(), 12).unwrap();
    // From x = 0 at t = 1 s, 0.1 m/s: at t = 2 s it is 0.1 m along.
    s.set_horizon(&ramp(1, 1.0, 2.0, 0.0, 0.1)).unwrap();
    let r = s.step(2.0, &ee(2.0, [0.0; 3]));
    assert!(r.locked && r.velocity == [0.0; 3]);
    assert_eq!(r.position[0], 0.0, "waits at x_{{k,0}}, not at 0.1 m");
    assert!((r.t_cum - 1.0).abs() < 1e-12, "t_cum = {}", r.t_cum);
    // The arm is there: the reference follows from the start, continuously.
    let r = s.step(2.01, &ee(2.01, [0.0; 3]));
    assert!(!r.locked);
    assert!((r.position[0] - 0.001).abs() < 1e-9, "{:?}", r.position);
}
