//! Feed-forward of the reference motion: nothing added for a reference at
//! rest, the inverse dynamics of the reference motion on it (independent
//! truth: J⁻¹ by inversion and RNEA), and closed-loop tracking on the exact
//! plant with and without it.

use super::*;

fn ff(coriolis: bool) -> ControllerConfig {
    ControllerConfig {
        feed_forward: true,
        coriolis_compensation: coriolis,
        ..ControllerConfig::default()
    }
}

#[test]
fn reference_at_rest_gives_todays_torque_bit_for_bit() {
    let model = arm();
    let states = [
        (
            dtp_robot::arm6::HOME_Q.to_vec(),
            vec![0.4, -0.3, 0.5, 0.2, -0.6, 0.9],
        ),
        (
            vec![0.3, -1.2, 1.4, -0.9, -1.2, 0.5],
            vec![-1.0, 0.5, 0.2, 0.0, 0.3, -0.4],
        ),
    ];
    for coriolis in [true, false] {
        for (q, qd) in &states {
            let today = ControllerConfig {
                coriolis_compensation: coriolis,
                ..ControllerConfig::default()
            };
            let mut a = Controller::new(&today, model.clone()).expect("ctl");
            let mut b = Controller::new(&ff(coriolis), model.clone()).expect("ctl");
            let state = js(q, qd, 0.0);
            let mut r = reference_at(&a.measure(&state).expect("measure"));
            b.measure(&state).expect("measure");
            r.position[0] += 0.02;
            r.position[2] -= 0.01;
            let (mut ta, mut tb) = ([0.0; 6], [0.0; 6]);
            a.step(&state, &r, &mut ta).expect("a");
            b.step(&state, &r, &mut tb).expect("b");
            assert_eq!(ta, tb, "coriolis {coriolis}");
        }
    }
}

#[test]
fn on_the_reference_the_torque_is_the_inverse_dynamics_of_the_reference_motion() {
    // At a state on the reference (q̇ = J⁻¹ ẋ_d, no error), τ = M q̈_d + C q̇_d + g
    // with q̈_d = J⁻¹ (ẍ_d − J̇ q̇_d), computed here with an explicit inverse and RNEA.
    let model = arm();
    let mut d = model.new_data();
    let q = [0.3, -1.2, 1.4, -0.9, -1.2, 0.5];
    let (v, a) = ([0.3, -0.2, 0.15], [1.5, 0.8, -2.0]);
    let jac = model.tip_jacobian(&mut d, &q).expect("J").clone();
    let jinv = na::Matrix6::from_iterator(jac.iter().copied())
        .try_inverse()
        .expect("non-singular");
    let xd = na::Vector6::new(v[0], v[1], v[2], 0.0, 0.0, 0.0);
    let qd = jinv * xd;
    let jdqd = model.tip_jdot_qdot(&mut d, &q, qd.as_slice()).expect("J̇q̇");
    let xdd = na::Vector6::new(a[0], a[1], a[2], 0.0, 0.0, 0.0);
    let qdd = jinv * (xdd - jdqd);
    let want = model
        .rnea(&mut d, &q, qd.as_slice(), qdd.as_slice())
        .expect("rnea")
        .clone();
    for coriolis in [true, false] {
        let mut c = Controller::new(&ff(coriolis), model.clone()).expect("ctl");
        let state = js(&q, qd.as_slice(), 0.0);
        let mut r = reference_at(&c.measure(&state).expect("measure"));
        r.velocity = v;
        r.acceleration = a;
        let mut tau = [0.0; 6];
        c.step(&state, &r, &mut tau).expect("step");
        for i in 0..6 {
            assert!(
                (tau[i] - want[i]).abs() < 1e-9 * (1.0 + want[i].abs()),
                "coriolis {coriolis}, joint {i}: {} vs {}",
                tau[i],
                want[i]
            );
        }
    }
}

/// Minimum-jerk motion by `delta` in `duration` from `p0`: position, velocity, acceleration.
pub(super) fn min_jerk(
    p0: [f64; 3],
    delta: [f64; 3],
    duration: f64,
    t: f64,
) -> ([f64; 3], [f64; 3], [f64; 3]) {
    let s = (t / duration).clamp(0.0, 1.0);
    let (pos, vel, acc) = if t >= duration {
        (1.0, 0.0, 0.0)
    } else {
        (
            s * s * s * (10.0 - 15.0 * s + 6.0 * s * s),
            30.0 * s * s * (1.0 - s) * (1.0 - s) / duration,
            60.0 * s * (1.0 - s) * (1.0 - 2.0 * s) / (duration * duration),
        )
    };
    let mut out = ([0.0; 3], [0.0; 3], [0.0; 3]);
    for k in 0..3 {
        out.0[k] = p0[k] + delta[k] * pos;
        out.1[k] = delta[k] * vel;
        out.2[k] = delta[k] * acc;
    }
    out
}

/// Largest tip position error while tracking a 1 s minimum-jerk move (and
/// 0.5 s after it) on the exact, frictionless plant.
fn tracking_error(cfg: &ControllerConfig) -> f64 {
    let model = arm();
    let sim_cfg = SimConfig {
        viscous_friction: vec![0.0; 6],
        ..SimConfig::with_q0(&dtp_robot::arm6::HOME_Q)
    };
    let mut sim = Sim::new(&sim_cfg, model.clone()).expect("sim");
    let mut c = Controller::new(cfg, model).expect("ctl");
    let ee0 = c.measure(sim.state()).expect("measure");
    let mut r = reference_at(&ee0);
    let delta = [0.10, -0.05, 0.08];
    let mut tau = [0.0; 6];
    let mut worst: f64 = 0.0;
    for _ in 0..1500 {
        let t = sim.state().t;
        (r.position, r.velocity, r.acceleration) = min_jerk(ee0.position, delta, 1.0, t);
        r.t = t;
        c.step(sim.state(), &r, &mut tau).expect("ctl");
        sim.step(&tau).expect("sim");
        let (p, _, _) = min_jerk(ee0.position, delta, 1.0, sim.state().t);
        let tip = sim.tip_position();
        let e = ((0..3).map(|k| (tip[k] - p[k]).powi(2)).sum::<f64>()).sqrt();
        worst = worst.max(e);
    }
    worst
}

#[test]
fn feed_forward_tracks_a_smooth_reference_far_better_on_the_exact_plant() {
    let without = tracking_error(&ControllerConfig::default());
    let with = tracking_error(&ff(true));
    let with_no_coriolis = tracking_error(&ff(false));
    eprintln!(
        "min-jerk 14 cm in 1 s: max tracking error without feed-forward {:.3} mm, \
         with {:.4} mm (with coriolis_compensation off: {:.4} mm)",
        without * 1e3,
        with * 1e3,
        with_no_coriolis * 1e3
    );
    assert!(without > 1e-3, "the test should be demanding: {without}");
    assert!(with < 0.02 * without, "{with} vs {without}");
    assert!(
        with_no_coriolis < 0.02 * without,
        "{with_no_coriolis} vs {without}"
    );
}

#[test]
fn feed_forward_flag_parses_and_defaults_off() {
    let c: ControllerConfig = serde_json::from_str(r#"{"feed_forward": true}"#).expect("parse");
    assert!(c.feed_forward && c.coriolis_compensation);
    assert!(!ControllerConfig::default().feed_forward);
}
