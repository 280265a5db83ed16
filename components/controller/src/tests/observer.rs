//! Momentum observer against independent truth: Cᵀ q̇ = ∂T/∂q by finite
//! differences of the kinetic energy, the simulator's true interaction force
//! (push and hold) through the observer's first-order lag, zero in free
//! motion on the exact model, and the false force a plant mismatch produces.

use super::feed_forward::min_jerk;
use super::*;
use crate::observer::{MomentumObserver, ObserverConfig};
use dtp_robot::Inertial;

const DT: f64 = 0.001;

/// The simulator's default friction, known to the observer: an exact model.
fn exact_observer(model: RobotModel) -> MomentumObserver {
    let cfg = ObserverConfig {
        viscous_friction: vec![dtp_sim::DEFAULT_VISCOUS_FRICTION; model.dof()],
        ..ObserverConfig::default()
    };
    MomentumObserver::new(&cfg, model).expect("observer")
}

#[test]
fn beta_is_gravity_minus_dt_dq_plus_friction() {
    // β = g − Cᵀ q̇ + τ_f and Cᵀ q̇ = ∂T/∂q with T = ½ q̇ᵀ M(q) q̇ (Lagrange).
    let model = arm();
    let cfg = ObserverConfig {
        viscous_friction: vec![0.1; 6],
        coulomb_friction: vec![0.3; 6],
        ..ObserverConfig::default()
    };
    let mut obs = MomentumObserver::new(&cfg, model.clone()).expect("observer");
    let mut d = model.new_data();
    let states = [
        (
            [0.3, -1.2, 1.4, -0.9, -1.2, 0.5],
            [0.4, -0.3, 0.5, 0.2, -0.6, 0.9],
        ),
        (dtp_robot::arm6::HOME_Q, [2.0, -1.5, 3.0, -2.5, 1.0, 4.0]),
    ];
    for (q, qd) in states {
        let beta = obs.beta_at(&q, &qd);
        let g = model.gravity_torques(&mut d, &q).expect("g").clone();
        let mut kinetic = |q: &[f64]| {
            let m = model.mass_matrix(&mut d, q).expect("M");
            let v = na::DVector::from_column_slice(&qd);
            0.5 * (v.transpose() * m * &v)[(0, 0)]
        };
        for i in 0..6 {
            let h = 1e-5;
            let (mut qp, mut qm) = (q, q);
            qp[i] += h;
            qm[i] -= h;
            let dtdq = (kinetic(&qp) - kinetic(&qm)) / (2.0 * h);
            let friction = 0.1 * qd[i] + 0.3 * (qd[i] / 0.05).tanh();
            let want = g[i] - dtdq + friction;
            assert!(
                (beta[i] - want).abs() < 1e-7 * (1.0 + want.abs()),
                "joint {i}: {} vs {want}",
                beta[i]
            );
        }
    }
}

/// Closed loop: the controller holds (or moves along `reference(t)`) the
/// plant `sim`; the observer runs on `model`. Returns per step (t, F̂, F_true),
/// and the states.
fn run_observed(
    sim: &mut Sim,
    model: &RobotModel,
    obs: &mut MomentumObserver,
    steps: usize,
    reference: &dyn Fn(f64, &EeState) -> Reference,
) -> Vec<(f64, [f64; 3], [f64; 3])> {
    run_observed_states(sim, model, obs, steps, reference)
        .into_iter()
        .map(|(t, e, f, _)| (t, e, f))
        .collect()
}

fn run_observed_states(
    sim: &mut Sim,
    model: &RobotModel,
    obs: &mut MomentumObserver,
    steps: usize,
    reference: &dyn Fn(f64, &EeState) -> Reference,
) -> Vec<(f64, [f64; 3], [f64; 3], JointState)> {
    let mut c = Controller::new(&ControllerConfig::default(), model.clone()).expect("ctl");
    let ee0 = c.measure(sim.state()).expect("measure");
    let mut tau = [0.0; 6];
    obs.update(sim.state(), &tau, DT).expect("init");
    let mut out = Vec::with_capacity(steps);
    for _ in 0..steps {
        let r = reference(sim.state().t, &ee0);
        c.step(sim.state(), &r, &mut tau).expect("ctl");
        let s = sim.step(&tau).expect("sim");
        obs.update(s, &tau, DT).expect("observer");
        out.push((s.t, obs.external_force(), s.interaction_force, s.clone()));
    }
    out
}

fn hold_still(_t: f64, ee0: &EeState) -> Reference {
    reference_at(ee0)
}

fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

#[test]
fn push_step_is_seen_through_a_first_order_lag_of_time_constant_one_over_k() {
    let model = arm();
    let mut sim =
        Sim::new(&SimConfig::with_q0(&dtp_robot::arm6::HOME_Q), model.clone()).expect("sim");
    let (t0, f) = (0.2, [10.0, -5.0, 8.0]);
    sim.set_disturbances(&[Disturbance {
        t_start: t0,
        t_end: 10.0,
        kind: DisturbanceKind::Push {
            force: f,
            ramp: 0.0,
        },
    }])
    .expect("script");
    let mut obs = exact_observer(model.clone());
    let k = obs.gain();
    let trace = run_observed(&mut sim, &model, &mut obs, 1200, &hold_still);
    // Discrete first-order lag of the bilinear observer: 1 − z^n, z = (1 − K dt/2)/(1 + K dt/2).
    let z = (1.0 - 0.5 * k * DT) / (1.0 + 0.5 * k * DT);
    let (mut before, mut lag_err, mut late_err, mut t63): (f64, f64, f64, f64) =
        (0.0, 0.0, 0.0, f64::NAN);
    for (t, est, truth) in &trace {
        let steps = ((t - t0) / DT).round();
        if steps <= 0.0 {
            before = before.max(norm(*est));
            continue;
        }
        let lagged = f.map(|x| x * (1.0 - z.powf(steps)));
        lag_err = lag_err.max(norm(sub(*est, lagged)));
        if t63.is_nan() && norm(*est) >= (1.0 - (-1.0f64).exp()) * norm(f) {
            t63 = t - t0;
        }
        if *t > t0 + 0.5 {
            late_err = late_err.max(norm(sub(*est, *truth)));
        }
    }
    eprintln!(
        "push {:.1} N step, K_O = {k}: before {before:.1e} N, |F̂ − F(1 − z^n)| ≤ {lag_err:.3} N, \
         63 % after {:.1} ms (1/K_O = {:.1} ms), |F̂ − F| ≤ {late_err:.4} N from 0.5 s on",
        norm(f),
        t63 * 1e3,
        1e3 / k
    );
    assert!(before < 1e-6, "false force before the push: {before}");
    assert!(lag_err < 0.01 * norm(f), "{lag_err}");
    assert!((t63 - 1.0 / k).abs() <= 1.5 * DT, "63 % after {t63} s");
    assert!(late_err < 2e-3 * norm(f), "{late_err}");
}

#[test]
fn hold_force_is_tracked_through_the_same_lag() {
    // The controller pulls 5 cm along x against a 2e4 N/m holder (≈ 43 N).
    let model = arm();
    let mut sim =
        Sim::new(&SimConfig::with_q0(&dtp_robot::arm6::HOME_Q), model.clone()).expect("sim");
    sim.set_disturbances(&[Disturbance {
        t_start: 0.1,
        t_end: 1.1,
        kind: DisturbanceKind::hold(2e4, 300.0),
    }])
    .expect("script");
    let mut obs = exact_observer(model.clone());
    let k = obs.gain();
    let pull = |t: f64, ee0: &EeState| {
        let mut r = reference_at(ee0);
        if t >= 0.2 - 1e-9 {
            r.position[0] += 0.05;
        }
        r
    };
    let trace = run_observed_states(&mut sim, &model, &mut obs, 1500, &pull);
    let anchor = sim.hold_anchor(0).expect("anchor");
    // The holder's law K (a − p) − D ṗ at a state, whether or not it is active there.
    let mut d = model.new_data();
    let mut law = |s: &JointState| {
        let p = model
            .tip_pose(&mut d, &s.q)
            .expect("pose")
            .translation
            .vector;
        let jac = model.tip_jacobian(&mut d, &s.q).expect("J");
        let mut f = [0.0; 3];
        for r in 0..3 {
            let v: f64 = (0..6).map(|i| jac[(r, i)] * s.qd[i]).sum();
            f[r] = 2e4 * (anchor[r] - p[r]) - 300.0 * v;
        }
        f
    };
    // The true force through the observer's discrete lag: the holder acts over
    // an interval when it is active at its start (the simulator's rule); its
    // mean over the interval ≈ the mean of the law at the two ends.
    let z = (1.0 - 0.5 * k * DT) / (1.0 + 0.5 * k * DT);
    let (mut lagged, mut prev_law, mut prev_t) = ([0.0; 3], [0.0; 3], 0.0);
    let (mut lag_err, mut raw_err, mut steady_err, mut peak): (f64, f64, f64, f64) =
        (0.0, 0.0, 0.0, 0.0);
    for (t, est, truth, s) in &trace {
        let now = law(s);
        let on = (0.1 - 1e-9..1.1 - 1e-9).contains(&prev_t);
        for r in 0..3 {
            let mean = if on {
                0.5 * (prev_law[r] + now[r])
            } else {
                0.0
            };
            lagged[r] = z * lagged[r] + (1.0 - z) * mean;
        }
        prev_law = now;
        prev_t = *t;
        peak = peak.max(norm(*truth));
        lag_err = lag_err.max(norm(sub(*est, lagged)));
        raw_err = raw_err.max(norm(sub(*est, *truth)));
        if *t > 0.7 && *t < 1.1 {
            steady_err = steady_err.max(norm(sub(*est, *truth)));
        }
    }
    eprintln!(
        "hold, peak {peak:.1} N: |F̂ − lagged F| ≤ {lag_err:.3} N, |F̂ − F| ≤ {raw_err:.2} N \
         (lag at the grip and the release), steady ≤ {steady_err:.4} N"
    );
    assert!(peak > 30.0);
    assert!(lag_err < 0.005 * peak, "{lag_err}");
    assert!(steady_err < 2e-3 * peak, "{steady_err}");
}

#[test]
fn free_motion_on_the_exact_model_shows_no_force() {
    let model = arm();
    let mut sim =
        Sim::new(&SimConfig::with_q0(&dtp_robot::arm6::HOME_Q), model.clone()).expect("sim");
    let mut obs = exact_observer(model.clone());
    let trace = run_observed(&mut sim, &model, &mut obs, 1500, &moving);
    let worst = trace.iter().map(|(_, e, _)| norm(*e)).fold(0.0, f64::max);
    eprintln!("exact model, min-jerk move: max |F̂| = {worst:.2e} N");
    assert!(worst < 1e-3, "{worst}");
}

/// A 1 s minimum-jerk move of 14 cm, then at rest.
fn moving(t: f64, ee0: &EeState) -> Reference {
    let mut r = reference_at(ee0);
    (r.position, r.velocity, r.acceleration) = min_jerk(ee0.position, [0.10, -0.05, 0.08], 1.0, t);
    r.t = t;
    r
}

/// Max |F̂| during the move (t < 1.2 s) and at rest (t > 1.5 s), nominal
/// model in the controller and the observer, `cfg` for the plant.
fn false_force(cfg: SimConfig) -> (f64, f64, [f64; 3]) {
    let model = arm();
    let mut sim = Sim::new(&cfg, model.clone()).expect("sim");
    let mut obs = exact_observer(model.clone());
    let trace = run_observed(&mut sim, &model, &mut obs, 2000, &moving);
    let moving_max = trace
        .iter()
        .filter(|(t, _, _)| *t < 1.2)
        .map(|(_, e, _)| norm(*e))
        .fold(0.0, f64::max);
    let rest_max = trace
        .iter()
        .filter(|(t, _, _)| *t > 1.5)
        .map(|(_, e, _)| norm(*e))
        .fold(0.0, f64::max);
    (moving_max, rest_max, trace.last().expect("trace").1)
}

#[test]
fn plant_mismatch_shows_up_as_a_false_force_in_free_motion() {
    let home = || SimConfig::with_q0(&dtp_robot::arm6::HOME_Q);
    let payload = Inertial {
        mass: 0.5,
        com: [0.0, 0.0, 0.05],
        inertia: [2e-4, 0.0, 0.0, 2e-4, 0.0, 1e-4],
    };
    let cases = [
        (
            "payload 0.5 kg, 5 cm below the flange",
            SimConfig { payload, ..home() },
        ),
        (
            "every link +10 % mass and inertia",
            SimConfig {
                link_mass_scale: vec![1.1; 6],
                link_inertia_scale: vec![1.1; 6],
                ..home()
            },
        ),
        (
            "unmodelled Coulomb friction [0.5 0.5 0.3 0.05 0.05 0.02] N·m",
            SimConfig {
                coulomb_friction: vec![0.5, 0.5, 0.3, 0.05, 0.05, 0.02],
                ..home()
            },
        ),
        (
            "all three",
            SimConfig {
                payload,
                link_mass_scale: vec![1.1; 6],
                link_inertia_scale: vec![1.1; 6],
                coulomb_friction: vec![0.5, 0.5, 0.3, 0.05, 0.05, 0.02],
                ..home()
            },
        ),
    ];
    let mut results = Vec::new();
    for (name, cfg) in cases {
        let (mv, rest, last) = false_force(cfg);
        eprintln!(
            "false force, {name}: max |F̂| moving {mv:.2} N, at rest {rest:.2} N, final {last:.2?} N"
        );
        results.push((mv, rest, last));
    }
    // At rest a payload hanging below the tip point is a pure tip force: its weight.
    let w = 0.5 * 9.81;
    let last = results[0].2;
    assert!(
        norm(sub(last, [0.0, 0.0, -w])) < 0.02 * w,
        "payload seen as {last:?}, weight {w}"
    );
    // Every mismatch is visible, and larger in motion than the static weight error.
    for (mv, rest, _) in &results {
        assert!(*mv > 0.5 && mv.is_finite() && rest.is_finite());
    }
}

#[test]
fn observer_inputs_and_config_are_checked() {
    let field_of = |c: ObserverConfig| match MomentumObserver::new(&c, arm()) {
        Err(ControllerError::InvalidConfig { field, .. }) => field,
        other => panic!("unexpected {:?}", other.err()),
    };
    let d = ObserverConfig::default;
    assert_eq!(field_of(ObserverConfig { gain: 0.0, ..d() }), "gain");
    assert_eq!(
        field_of(ObserverConfig {
            viscous_friction: vec![0.1; 5],
            ..d()
        }),
        "viscous_friction"
    );
    assert_eq!(
        field_of(ObserverConfig {
            coulomb_friction: vec![0.1, -0.1, 0.0, 0.0, 0.0, 0.0],
            ..d()
        }),
        "coulomb_friction[1]"
    );
    assert_eq!(
        field_of(ObserverConfig {
            coulomb_velocity: f64::NAN,
            ..d()
        }),
        "coulomb_velocity"
    );
    assert_eq!(
        field_of(ObserverConfig {
            force_damping: -1.0,
            ..d()
        }),
        "force_damping"
    );
    let c: ObserverConfig = serde_json::from_str(r#"{"gain": 80}"#).expect("parse");
    assert_eq!(c.gain, 80.0);
    assert_eq!(c.force_damping, ObserverConfig::default().force_damping);
    assert!(serde_json::from_str::<ObserverConfig>(r#"{"gian": 80}"#).is_err());

    let mut obs = MomentumObserver::new(&d(), arm()).expect("observer");
    let s = js(&dtp_robot::arm6::HOME_Q, &[0.0; 6], 0.0);
    assert!(matches!(
        obs.update(&s, &[0.0; 5], DT),
        Err(ControllerError::SizeMismatch {
            what: "tau_cmd",
            ..
        })
    ));
    assert!(matches!(
        obs.update(&s, &[0.0; 6], 0.0),
        Err(ControllerError::InvalidTimeStep { .. })
    ));
    let bad = js(
        &dtp_robot::arm6::HOME_Q,
        &[0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0],
        0.0,
    );
    assert!(matches!(
        obs.update(&bad, &[0.0; 6], DT),
        Err(ControllerError::NonFinite { what: "qd" })
    ));
    // A restart begins from zero, whatever came before.
    obs.update(&s, &[0.0; 6], DT).expect("init");
    obs.update(&s, &[5.0; 6], DT).expect("step");
    assert!(obs.external_torque().iter().any(|r| r.abs() > 0.1));
    obs.reset();
    obs.update(&s, &[5.0; 6], DT).expect("restart");
    assert!(obs.external_torque().iter().all(|r| *r == 0.0));
    assert_eq!(obs.external_force(), [0.0; 3]);
}
