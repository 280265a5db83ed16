//! Controller tests against independent truth: closed-form Λ and D of a
//! gantry with a spherical wrist, a direct generalised-eigen computation
//! (Cholesky of Λ) of the double diagonalisation, closed-loop behaviour with
//! the simulator core (still at home, second-order step response).

use super::*;
use dtp_interfaces::{Disturbance, DisturbanceKind};
use dtp_sim::{Sim, SimConfig};

const ARM_URDF: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../urdf/dtp_arm6.urdf");
const MASSES: [f64; 6] = [3.0, 2.0, 1.5, 0.5, 0.4, 0.3];
const INERTIA: [[f64; 3]; 6] = [
    [0.01, 0.01, 0.01],
    [0.01, 0.01, 0.01],
    [0.01, 0.01, 0.01],
    [0.004, 0.003, 0.002],
    [0.003, 0.005, 0.002],
    [0.002, 0.003, 0.006],
];

/// Cartesian gantry (x, y, z prismatic) carrying a spherical wrist (x, y, z
/// revolute) whose bodies have their COM at the wrist centre = tip.
fn gantry_urdf() -> String {
    let mut s =
        String::from("<?xml version=\"1.0\"?>\n<robot name=\"gantry\">\n<link name=\"world\"/>\n");
    for i in 0..6 {
        let [ixx, iyy, izz] = INERTIA[i];
        s += &format!(
            "<link name=\"l{i}\"><inertial><origin xyz=\"0 0 0\" rpy=\"0 0 0\"/><mass value=\"{}\"/>\
             <inertia ixx=\"{ixx}\" ixy=\"0\" ixz=\"0\" iyy=\"{iyy}\" iyz=\"0\" izz=\"{izz}\"/></inertial></link>\n",
            MASSES[i]
        );
    }
    s += "<link name=\"tip\"/>\n";
    let axes = ["1 0 0", "0 1 0", "0 0 1"];
    for i in 0..6 {
        let parent = if i == 0 {
            "world".to_string()
        } else {
            format!("l{}", i - 1)
        };
        let kind = if i < 3 { "prismatic" } else { "revolute" };
        s += &format!(
            "<joint name=\"j{i}\" type=\"{kind}\"><parent link=\"{parent}\"/><child link=\"l{i}\"/>\
             <origin xyz=\"0 0 0\" rpy=\"0 0 0\"/><axis xyz=\"{}\"/>\
             <limit lower=\"-3\" upper=\"3\" effort=\"1000\" velocity=\"10\"/></joint>\n",
            axes[i % 3]
        );
    }
    s += "<joint name=\"jt\" type=\"fixed\"><parent link=\"l5\"/><child link=\"tip\"/>\
          <origin xyz=\"0 0 0\" rpy=\"0 0 0\"/></joint>\n</robot>\n";
    s
}

fn arm() -> RobotModel {
    RobotModel::from_urdf_file(
        ARM_URDF,
        dtp_robot::arm6::BASE_LINK,
        dtp_robot::arm6::TIP_LINK,
    )
    .expect("shipped arm loads")
}

fn js(q: &[f64], qd: &[f64], t: f64) -> JointState {
    JointState {
        t,
        seq: 0,
        q: q.to_vec().into(),
        qd: qd.to_vec().into(),
        tau: vec![0.0; q.len()].into(),
        interaction_force: [0.0; 3],
        interaction_torque: [0.0; 3],
    }
}

fn reference_at(ee: &EeState) -> Reference {
    Reference {
        t: ee.t,
        horizon_id: 0,
        position: ee.position,
        velocity: [0.0; 3],
        acceleration: [0.0; 3],
        quaternion_xyzw: ee.quaternion_xyzw,
        angular_velocity: [0.0; 3],
        angular_acceleration: [0.0; 3],
        locked: false,
        t_cum: 0.0,
    }
}

#[test]
fn gantry_damping_is_closed_form() {
    // At wrist angles 0 the tip Jacobian is the identity and M is diagonal:
    // Λ = diag(m_x, m_y, m_z, I_x, I_y, I_z), hence D = diag(2 ξ √(K Λ)).
    let model = RobotModel::from_urdf_str(&gantry_urdf(), "world", "tip").expect("urdf");
    let cfg = ControllerConfig::default();
    let mut c = Controller::new(&cfg, model).expect("ctl");
    let q = [0.3, -0.2, 0.1, 0.0, 0.0, 0.0];
    let state = js(&q, &[0.0; 6], 0.0);
    let ee = c.measure(&state).expect("measure");
    let mut tau = [0.0; 6];
    c.step(&state, &reference_at(&ee), &mut tau).expect("step");
    let m_lin = |a: usize| MASSES[a..].iter().sum::<f64>();
    let lam = [
        m_lin(0),
        m_lin(1),
        m_lin(2),
        INERTIA[3][0] + INERTIA[4][0] + INERTIA[5][0],
        INERTIA[4][1] + INERTIA[5][1],
        INERTIA[5][2],
    ];
    let d = c.damping_matrix();
    let l = c.cartesian_inertia();
    for r in 0..6 {
        for col in 0..6 {
            let (want_d, want_l) = if r == col {
                (2.0 * 0.7 * (cfg.stiffness[r] * lam[r]).sqrt(), lam[r])
            } else {
                (0.0, 0.0)
            };
            assert!(
                (d[(r, col)] - want_d).abs() < 1e-9 * (1.0 + want_d),
                "D[{r},{col}] = {} vs {want_d}",
                d[(r, col)]
            );
            assert!((l[(r, col)] - want_l).abs() < 1e-9 * (1.0 + want_l));
        }
    }
    // Different per-axis ratios land on their own axes.
    let ratios = [0.5, 0.6, 0.7, 0.8, 0.9, 1.0];
    let cfg2 = ControllerConfig {
        damping_ratio: ratios,
        ..ControllerConfig::default()
    };
    let model = RobotModel::from_urdf_str(&gantry_urdf(), "world", "tip").expect("urdf");
    let mut c2 = Controller::new(&cfg2, model).expect("ctl");
    c2.step(&state, &reference_at(&ee), &mut tau).expect("step");
    for r in 0..6 {
        let want = 2.0 * ratios[r] * (cfg.stiffness[r] * lam[r]).sqrt();
        assert!((c2.damping_matrix()[(r, r)] - want).abs() < 1e-9 * want);
    }
}

/// Λ by direct inversion, then the generalised eigenproblem K v = ω² Λ v by
/// Cholesky of Λ (a different route from the controller's S Λ⁻¹ S).
fn direct_double_diagonalisation(
    model: &RobotModel,
    q: &[f64],
    k: &[f64; 6],
    xi: f64,
) -> (
    na::Matrix6<f64>,
    na::Matrix6<f64>,
    na::Matrix6<f64>,
    na::Vector6<f64>,
) {
    let mut d = model.new_data();
    let j = model.tip_jacobian(&mut d, q).expect("J").clone();
    let m = model.mass_matrix(&mut d, q).expect("M").clone();
    let minv = m.try_inverse().expect("M invertible");
    let linv = &j * minv * j.transpose();
    let linv = na::Matrix6::from_iterator(linv.iter().copied());
    let lambda = linv.try_inverse().expect("nonsingular");
    let lambda = (lambda + lambda.transpose()) * 0.5;
    let l = lambda.cholesky().expect("Λ SPD").l();
    let linv_l = l.try_inverse().expect("L");
    let kk = na::Matrix6::from_diagonal(&na::Vector6::from_column_slice(k));
    let a = linv_l * kk * linv_l.transpose();
    let eig = na::SymmetricEigen::new((a + a.transpose()) * 0.5);
    let qm = l * eig.eigenvectors;
    let d0 = eig.eigenvalues.map(|s| 2.0 * xi * s.sqrt());
    let dmat = qm * na::Matrix6::from_diagonal(&d0) * qm.transpose();
    (lambda, dmat, qm, d0)
}

#[test]
fn arm_damping_matches_direct_generalised_eigen_solution() {
    let model = arm();
    let cfg = ControllerConfig::default();
    let mut c = Controller::new(&cfg, model.clone()).expect("ctl");
    let configs = [
        dtp_robot::arm6::HOME_Q.to_vec(),
        vec![0.3, -1.2, 1.4, -0.9, -1.2, 0.5],
        vec![-1.0, -2.2, 1.0, -2.0, 1.3, -0.7],
    ];
    for q in configs {
        let state = js(&q, &[0.1, -0.2, 0.3, 0.0, 0.2, -0.1], 0.0);
        let ee = c.measure(&state).expect("measure");
        let mut tau = [0.0; 6];
        c.step(&state, &reference_at(&ee), &mut tau).expect("step");
        let d = c.damping_matrix();
        let (lambda, d_ref, qm, d0) =
            direct_double_diagonalisation(&model, &q, &cfg.stiffness, 0.7);
        let scale = d_ref.norm();
        assert!(
            (d - d_ref).norm() < 1e-8 * scale,
            "D differs: {d} vs {d_ref}"
        );
        assert!((c.cartesian_inertia() - lambda).norm() < 1e-8 * lambda.norm());
        // Symmetric positive definite.
        assert!((d - d.transpose()).norm() < 1e-12 * scale);
        let ev = na::SymmetricEigen::new(d).eigenvalues;
        assert!(ev.iter().all(|e| *e > 0.0), "D eigenvalues {ev}");
        // Identities of the double diagonalisation: Q Qᵀ = Λ, Q⁻¹ K Q⁻ᵀ and
        // Q⁻¹ D Q⁻ᵀ diagonal with D₀ = 2 ξ K₀^{1/2}.
        let qinv = qm.try_inverse().expect("Q");
        assert!((qm * qm.transpose() - lambda).norm() < 1e-9 * lambda.norm());
        let d_modal = qinv * d * qinv.transpose();
        for r in 0..6 {
            for col in 0..6 {
                let want = if r == col { d0[r] } else { 0.0 };
                assert!(
                    (d_modal[(r, col)] - want).abs() < 1e-7 * d0.max(),
                    "modal D[{r},{col}] = {} vs {want}",
                    d_modal[(r, col)]
                );
            }
        }
    }
}

#[test]
fn zero_error_gives_gravity_compensation_only() {
    let model = arm();
    let mut d = model.new_data();
    for coriolis in [true, false] {
        let cfg = ControllerConfig {
            coriolis_compensation: coriolis,
            ..ControllerConfig::default()
        };
        let mut c = Controller::new(&cfg, model.clone()).expect("ctl");
        let q = [0.3, -1.2, 1.4, -0.9, -1.2, 0.5];
        let state = js(&q, &[0.0; 6], 1.0);
        let ee = c.measure(&state).expect("measure");
        let mut tau = [0.0; 6];
        c.step(&state, &reference_at(&ee), &mut tau).expect("step");
        let g = model.gravity_torques(&mut d, &q).expect("g");
        for i in 0..6 {
            assert!(
                (tau[i] - g[i]).abs() < 1e-9,
                "joint {i}: {} vs {}",
                tau[i],
                g[i]
            );
        }
    }
}

#[test]
fn stiffness_term_matches_jt_k_e_for_a_small_offset() {
    // Reference displaced by δ along x at rest: τ − g = Jᵀ K [δ, 0...].
    let model = arm();
    let mut c = Controller::new(&ControllerConfig::default(), model.clone()).expect("ctl");
    let q = dtp_robot::arm6::HOME_Q;
    let state = js(&q, &[0.0; 6], 0.0);
    let ee = c.measure(&state).expect("measure");
    let mut r = reference_at(&ee);
    r.position[0] += 0.01;
    // Rotate the reference by 0.02 rad about z (base frame).
    let rz = na::UnitQuaternion::from_axis_angle(&na::Vector3::z_axis(), 0.02);
    let [x, y, z, w] = ee.quaternion_xyzw;
    let qr = rz * na::UnitQuaternion::from_quaternion(na::Quaternion::new(w, x, y, z));
    r.quaternion_xyzw = [qr.i, qr.j, qr.k, qr.w];
    let mut tau = [0.0; 6];
    c.step(&state, &r, &mut tau).expect("step");
    let mut d = model.new_data();
    let j = model.tip_jacobian(&mut d, &q).expect("J").clone();
    let g = model.gravity_torques(&mut d, &q).expect("g").clone();
    // e_o = 2 sin(θ/2) about z.
    let f = na::Vector6::new(
        900.0 * 0.01,
        0.0,
        0.0,
        0.0,
        0.0,
        150.0 * 2.0 * (0.01f64).sin(),
    );
    let want = j.transpose() * f + g;
    for i in 0..6 {
        assert!(
            (tau[i] - want[i]).abs() < 1e-9,
            "joint {i}: {} vs {}",
            tau[i],
            want[i]
        );
    }
}

#[test]
fn arm_stays_still_at_home_for_10_s() {
    let model = arm();
    let mut sim =
        Sim::new(&SimConfig::with_q0(&dtp_robot::arm6::HOME_Q), model.clone()).expect("sim");
    let mut c = Controller::new(&ControllerConfig::default(), model).expect("ctl");
    let ee0 = c.measure(sim.state()).expect("measure");
    let r = reference_at(&ee0);
    let p0 = sim.tip_position();
    let mut tau = [0.0; 6];
    let mut max_drift: f64 = 0.0;
    for _ in 0..10_000 {
        c.step(sim.state(), &r, &mut tau).expect("ctl");
        sim.step(&tau).expect("sim");
        let p = sim.tip_position();
        let drift = ((0..3).map(|k| (p[k] - p0[k]).powi(2)).sum::<f64>()).sqrt();
        max_drift = max_drift.max(drift);
    }
    assert!(max_drift < 1e-6, "tip drift {max_drift} m");
}

#[test]
fn step_response_overshoot_is_second_order_value() {
    // 1 mm step of the reference along each axis from rest at home; each
    // Cartesian mode is damped with ξ = 0.7, so the overshoot should be near
    // exp(−πξ/√(1−ξ²)) = 4.6 %. The raw coordinate mixes modes of different
    // frequencies (margin ±1.5 %); the modal coordinates z = Qᵀ x (Q from the
    // direct generalised-eigen solution) must each show 4.6 % (see
    // `orientation_step_decouples_into_second_order_modes`).
    let expected = (-std::f64::consts::PI * 0.7 / (1.0f64 - 0.49).sqrt()).exp();
    let model = arm();
    let (_, _, qm, _) =
        direct_double_diagonalisation(&model, &dtp_robot::arm6::HOME_Q, &PAPER_STIFFNESS, 0.7);
    for axis in 0..3 {
        let cfg = SimConfig {
            viscous_friction: vec![0.0; 6],
            ..SimConfig::with_q0(&dtp_robot::arm6::HOME_Q)
        };
        let mut sim = Sim::new(&cfg, model.clone()).expect("sim");
        let mut c = Controller::new(&ControllerConfig::default(), model.clone()).expect("ctl");
        let ee0 = c.measure(sim.state()).expect("measure");
        let [x, y, z, w] = ee0.quaternion_xyzw;
        let q0 = na::UnitQuaternion::from_quaternion(na::Quaternion::new(w, x, y, z));
        let mut r = reference_at(&ee0);
        let step = 0.001;
        r.position[axis] += step;
        let err = |ee: &EeState| {
            let [x, y, z, w] = ee.quaternion_xyzw;
            let q = na::UnitQuaternion::from_quaternion(na::Quaternion::new(w, x, y, z));
            let rot = (q * q0.inverse()).scaled_axis();
            na::Vector6::new(
                ee.position[0] - r.position[0],
                ee.position[1] - r.position[1],
                ee.position[2] - r.position[2],
                rot.x,
                rot.y,
                rot.z,
            )
        };
        let z0 = qm.transpose() * err(&ee0);
        let mut zmin = na::Vector6::from_element(f64::INFINITY);
        let mut tau = [0.0; 6];
        let mut peak = f64::NEG_INFINITY;
        for _ in 0..3000 {
            c.step(sim.state(), &r, &mut tau).expect("ctl");
            sim.step(&tau).expect("sim");
            peak = peak.max(sim.tip_position()[axis] - ee0.position[axis]);
            let ee = c.measure(sim.state()).expect("measure");
            let zr = qm.transpose() * err(&ee);
            for m in 0..6 {
                zmin[m] = zmin[m].min(zr[m] / z0[m]);
            }
        }
        let settled = sim.tip_position()[axis] - ee0.position[axis];
        let overshoot = peak / step - 1.0;
        eprintln!(
            "axis {axis}: overshoot {:.2} % (2nd-order {:.2} %)",
            overshoot * 100.0,
            expected * 100.0
        );
        assert!(
            (settled - step).abs() < 1e-5,
            "axis {axis} settled at {settled}"
        );
        assert!(
            (overshoot - expected).abs() < 0.015,
            "axis {axis}: overshoot {overshoot}, expected {expected} ± 1.5 %"
        );
        let zmax = z0.amax();
        for m in 0..6 {
            if z0[m].abs() < 0.2 * zmax {
                continue;
            }
            let modal = -zmin[m];
            eprintln!(
                "axis {axis}, mode {m}: modal overshoot {:.2} %",
                modal * 100.0
            );
            assert!(
                (modal - expected).abs() < 0.015,
                "axis {axis} mode {m}: overshoot {modal}, expected {expected} ± 1.5 %"
            );
        }
    }
}

#[test]
fn acceleration_estimate_converges_to_true_constant_acceleration() {
    // Pushed gantry without gravity: the tip accelerates at exactly F/m.
    let mut model = RobotModel::from_urdf_str(&gantry_urdf(), "world", "tip").expect("urdf");
    model.set_gravity([0.0; 3]);
    let cfg = SimConfig {
        viscous_friction: vec![0.0; 6],
        ..SimConfig::with_q0(&[0.0; 6])
    };
    let mut sim = Sim::new(&cfg, model.clone()).expect("sim");
    let f = [2.0, -1.0, 0.5];
    sim.set_disturbances(&[Disturbance {
        t_start: 0.0,
        t_end: 10.0,
        kind: DisturbanceKind::Push {
            force: f,
            ramp: 0.0,
        },
    }])
    .expect("script");
    let mut c = Controller::new(&ControllerConfig::default(), model).expect("ctl");
    let mut ee = c.measure(sim.state()).expect("measure");
    for _ in 0..500 {
        sim.step(&[0.0; 6]).expect("sim");
        ee = c.measure(sim.state()).expect("measure");
        // Measuring the same state twice does not disturb the filter.
        assert_eq!(c.measure(sim.state()).expect("again"), ee);
    }
    let m = [7.7, 4.7, 2.7];
    for a in 0..3 {
        let want = f[a] / m[a];
        assert!(
            (ee.acceleration[a] - want).abs() < 1e-6 * want.abs(),
            "{:?}",
            ee.acceleration
        );
        assert!((ee.velocity[a] - want * sim.state().t).abs() < 1e-9);
    }
}

#[test]
fn bad_inputs_are_errors_without_panic() {
    let mut c = Controller::new(&ControllerConfig::default(), arm()).expect("ctl");
    let q = dtp_robot::arm6::HOME_Q;
    let state = js(&q, &[0.0; 6], 0.0);
    let ee = c.measure(&state).expect("measure");
    let good = reference_at(&ee);
    let mut tau = [7.0; 6];
    let mut r = good;
    r.position[1] = f64::NAN;
    assert!(matches!(
        c.step(&state, &r, &mut tau),
        Err(ControllerError::NonFinite { .. })
    ));
    let mut r = good;
    r.velocity[2] = f64::INFINITY;
    assert!(c.step(&state, &r, &mut tau).is_err());
    let mut r = good;
    r.quaternion_xyzw = [0.0; 4];
    assert!(matches!(
        c.step(&state, &r, &mut tau),
        Err(ControllerError::ZeroQuaternion)
    ));
    assert_eq!(tau, [7.0; 6], "tau_out touched on error");
    let mut short = [0.0; 5];
    assert!(matches!(
        c.step(&state, &good, &mut short),
        Err(ControllerError::SizeMismatch {
            what: "tau_out",
            ..
        })
    ));
    let bad_js = js(&q[..5], &[0.0; 5], 0.0);
    assert!(matches!(
        c.step(&bad_js, &good, &mut tau),
        Err(ControllerError::SizeMismatch { .. })
    ));
    assert!(c.measure(&bad_js).is_err());
    let nan_js = js(&q, &[0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0], 0.0);
    assert!(matches!(
        c.measure(&nan_js),
        Err(ControllerError::NonFinite { what: "qd" })
    ));
    // Still works afterwards.
    c.step(&state, &good, &mut tau).expect("step");
}

#[test]
fn torque_is_saturated_at_effort_limits() {
    let model = arm();
    let limits: Vec<f64> = model.joints().iter().map(|j| j.effort_limit).collect();
    let mut c = Controller::new(&ControllerConfig::default(), model).expect("ctl");
    let state = js(&dtp_robot::arm6::HOME_Q, &[0.0; 6], 0.0);
    let ee = c.measure(&state).expect("measure");
    let mut r = reference_at(&ee);
    r.position[0] += 100.0; // 90 kN of spring force
    let mut tau = [0.0; 6];
    c.step(&state, &r, &mut tau).expect("step");
    assert!(tau.iter().zip(&limits).all(|(t, l)| t.abs() <= *l));
    assert!(tau.iter().zip(&limits).any(|(t, l)| t.abs() == *l));
}

#[test]
fn near_singularity_damping_stays_finite() {
    // Stretched arm (shoulder lift / elbow / wrist aligned): Λ⁻¹ is close to singular.
    let mut c = Controller::new(&ControllerConfig::default(), arm()).expect("ctl");
    let model = arm();
    let mut data = model.new_data();
    let h = std::f64::consts::FRAC_PI_2;
    for q in [[0.0; 6], [0.0, -h, 0.0, -h, 0.0, 0.0]] {
        // The configuration is singular: J loses rank.
        let jac = model.tip_jacobian(&mut data, &q).expect("J").clone();
        let sv = jac.singular_values();
        assert!(sv.min() < 1e-6, "not singular: {sv}");
        let state = js(&q, &[0.0; 6], 0.0);
        let ee = c.measure(&state).expect("measure");
        let mut r = reference_at(&ee);
        r.position[2] += 0.01;
        let mut tau = [0.0; 6];
        c.step(&state, &r, &mut tau).expect("step");
        assert!(tau.iter().all(|t| t.is_finite()));
        let d = c.damping_matrix();
        assert!(d.iter().all(|x| x.is_finite()));
        // Bounded by the regularisation: |D| ≤ 2 ξ max(K) / ω_min.
        assert!(d.norm() <= 6.0 * 2.0 * 0.7 * 900.0 / 0.5);
    }
}

#[test]
fn config_validation_names_the_field() {
    let field_of = |c: ControllerConfig| match c.validate() {
        Err(ControllerError::InvalidConfig { field, .. }) => field,
        other => panic!("unexpected {other:?}"),
    };
    let mut c = ControllerConfig::default();
    c.stiffness[4] = 0.0;
    assert_eq!(field_of(c), "stiffness[4]");
    let mut c = ControllerConfig::default();
    c.damping_ratio[1] = f64::NAN;
    assert_eq!(field_of(c), "damping_ratio[1]");
    let c = ControllerConfig {
        min_natural_frequency: -1.0,
        ..ControllerConfig::default()
    };
    assert_eq!(field_of(c), "min_natural_frequency");
    let c = ControllerConfig {
        acceleration_cutoff_hz: 0.0,
        ..ControllerConfig::default()
    };
    assert_eq!(field_of(c), "acceleration_cutoff_hz");
    assert!(ControllerConfig::default().validate().is_ok());
}

#[test]
fn orientation_step_decouples_into_second_order_modes() {
    // 0.01 rad step of the orientation reference about each base axis. The
    // Cartesian error x = [p − p_ref; θ u of q q_ref⁻¹] obeys Λ ẍ + D ẋ + K x = 0,
    // so with Λ = Q Qᵀ, K = Q K₀ Qᵀ, D = Q D₀ Qᵀ the modal coordinates z = Qᵀ x
    // decouple, and each must undershoot zero by the second-order value for
    // ξ = 0.7 (4.6 %). Q comes from the direct generalised-eigen solution.
    // A pure rotation step excites coupled translation/rotation modes, so the
    // raw angle shows a smaller overshoot; the modes must not.
    let expected = (-std::f64::consts::PI * 0.7 / (1.0f64 - 0.49).sqrt()).exp();
    let model = arm();
    let (_, _, qm, _) =
        direct_double_diagonalisation(&model, &dtp_robot::arm6::HOME_Q, &PAPER_STIFFNESS, 0.7);
    for axis in 0..3 {
        let cfg = SimConfig {
            viscous_friction: vec![0.0; 6],
            ..SimConfig::with_q0(&dtp_robot::arm6::HOME_Q)
        };
        let mut sim = Sim::new(&cfg, model.clone()).expect("sim");
        let mut c = Controller::new(&ControllerConfig::default(), model.clone()).expect("ctl");
        let ee0 = c.measure(sim.state()).expect("measure");
        let [x, y, z, w] = ee0.quaternion_xyzw;
        let q0 = na::UnitQuaternion::from_quaternion(na::Quaternion::new(w, x, y, z));
        let mut ax = na::Vector3::zeros();
        ax[axis] = 1.0;
        let step = 0.01;
        let qr = na::UnitQuaternion::from_scaled_axis(ax * step) * q0;
        let mut r = reference_at(&ee0);
        r.quaternion_xyzw = [qr.i, qr.j, qr.k, qr.w];
        let err = |ee: &EeState| {
            let [x, y, z, w] = ee.quaternion_xyzw;
            let q = na::UnitQuaternion::from_quaternion(na::Quaternion::new(w, x, y, z));
            let rot = (q * qr.inverse()).scaled_axis();
            na::Vector6::new(
                ee.position[0] - r.position[0],
                ee.position[1] - r.position[1],
                ee.position[2] - r.position[2],
                rot.x,
                rot.y,
                rot.z,
            )
        };
        let z0 = qm.transpose() * err(&ee0);
        let mut zmin = na::Vector6::from_element(f64::INFINITY);
        let mut tau = [0.0; 6];
        let mut last = na::Vector6::zeros();
        for _ in 0..3000 {
            c.step(sim.state(), &r, &mut tau).expect("ctl");
            sim.step(&tau).expect("sim");
            let ee = c.measure(sim.state()).expect("measure");
            last = err(&ee);
            let zr = qm.transpose() * last;
            for m in 0..6 {
                zmin[m] = zmin[m].min(zr[m] / z0[m]);
            }
        }
        assert!(last.norm() < 1e-6, "axis {axis} did not settle: {last}");
        let zmax = z0.amax();
        for m in 0..6 {
            if z0[m].abs() < 0.2 * zmax {
                continue; // barely excited mode: its ratio is noise
            }
            let overshoot = -zmin[m];
            eprintln!(
                "rot axis {axis}, mode {m}: modal overshoot {:.2} % (2nd-order {:.2} %)",
                overshoot * 100.0,
                expected * 100.0
            );
            assert!(
                (overshoot - expected).abs() < 0.015,
                "axis {axis} mode {m}: overshoot {overshoot}, expected {expected} ± 1.5 %"
            );
        }
    }
}

#[test]
fn closed_loop_near_singularity_is_stable() {
    // Arm almost stretched (elbow 0.05 rad, wrist 2 at 0.05 rad): Λ⁻¹ is
    // nearly singular. A 1 cm reference offset must be approached without blow-up.
    let model = arm();
    let h = std::f64::consts::FRAC_PI_2;
    let q0 = [0.0, -h, 0.05, -h, 0.05, 0.0];
    let mut sim = Sim::new(&SimConfig::with_q0(&q0), model.clone()).expect("sim");
    let mut c = Controller::new(&ControllerConfig::default(), model).expect("ctl");
    let ee0 = c.measure(sim.state()).expect("measure");
    let mut r = reference_at(&ee0);
    r.position[0] += 0.01;
    let mut tau = [0.0; 6];
    for _ in 0..3000 {
        c.step(sim.state(), &r, &mut tau).expect("ctl");
        assert!(tau.iter().all(|t| t.is_finite()));
        sim.step(&tau).expect("sim");
    }
    let p = sim.tip_position();
    let err = ((0..3).map(|k| (p[k] - r.position[k]).powi(2)).sum::<f64>()).sqrt();
    assert!(err < 2e-3, "tip {p:?} far from the reference: {err}");
    assert!(
        sim.state().qd.iter().all(|v| v.abs() < 1e-2),
        "still moving: {:?}",
        sim.state().qd
    );
}

mod props {
    use super::*;
    use proptest::prelude::*;
    use proptest::test_runner::{Config, RngSeed};

    proptest! {
        #![proptest_config(Config {
            cases: 200,
            rng_seed: RngSeed::Fixed(0x5eed_c0de),
            failure_persistence: None,
            ..Config::default()
        })]
        /// Any finite state and reference: finite torque within the limits,
        /// D symmetric positive semi-definite, Λ symmetric.
        #[test]
        fn torque_finite_and_bounded(
            q in proptest::array::uniform6(-3.0f64..3.0),
            qd in proptest::array::uniform6(-3.0f64..3.0),
            dp in proptest::array::uniform3(-0.5f64..0.5),
            vr in proptest::array::uniform3(-1.0f64..1.0),
            quat in proptest::array::uniform4(-1.0f64..1.0),
        ) {
            let model = arm();
            let limits: Vec<f64> = model.joints().iter().map(|j| j.effort_limit).collect();
            let mut c = Controller::new(&ControllerConfig::default(), model).expect("ctl");
            let state = js(&q, &qd, 0.0);
            let ee = c.measure(&state).expect("measure");
            prop_assume!(quat.iter().map(|x| x * x).sum::<f64>() > 1e-3);
            let mut r = reference_at(&ee);
            for k in 0..3 {
                r.position[k] += dp[k];
            }
            r.velocity = vr;
            r.quaternion_xyzw = quat;
            let mut tau = [0.0; 6];
            c.step(&state, &r, &mut tau).expect("step");
            for i in 0..6 {
                prop_assert!(tau[i].is_finite() && tau[i].abs() <= limits[i]);
            }
            let d = c.damping_matrix();
            prop_assert!((d - d.transpose()).norm() <= 1e-9 * d.norm());
            let ev = na::SymmetricEigen::new(d).eigenvalues;
            prop_assert!(ev.min() > -1e-9 * ev.max(), "D eigenvalues {}", ev);
            let l = c.cartesian_inertia();
            prop_assert!((l - l.transpose()).norm() <= 1e-9 * l.norm());
        }
    }
}

#[test]
fn config_parses_from_json_with_defaults_and_rejects_unknown_fields() {
    let c: ControllerConfig =
        serde_json::from_str(r#"{"coriolis_compensation": false}"#).expect("parse");
    assert!(!c.coriolis_compensation);
    assert_eq!(c.stiffness, PAPER_STIFFNESS);
    assert_eq!(c.damping_ratio, [0.7; 6]);
    assert!(serde_json::from_str::<ControllerConfig>(r#"{"stifness": [1,1,1,1,1,1]}"#).is_err());
    let d: ControllerConfig = serde_json::from_str("{}").expect("parse");
    assert_eq!(d, ControllerConfig::default());
}

#[test]
fn antipodal_reference_quaternion_gives_the_same_torque() {
    let mut c = Controller::new(&ControllerConfig::default(), arm()).expect("ctl");
    let state = js(
        &dtp_robot::arm6::HOME_Q,
        &[0.1, 0.0, -0.2, 0.3, 0.0, 0.1],
        0.0,
    );
    let ee = c.measure(&state).expect("measure");
    let mut r = reference_at(&ee);
    let rx = na::UnitQuaternion::from_axis_angle(&na::Vector3::x_axis(), 0.3);
    let [x, y, z, w] = ee.quaternion_xyzw;
    let qr = rx * na::UnitQuaternion::from_quaternion(na::Quaternion::new(w, x, y, z));
    r.quaternion_xyzw = [qr.i, qr.j, qr.k, qr.w];
    let mut t1 = [0.0; 6];
    c.step(&state, &r, &mut t1).expect("step");
    r.quaternion_xyzw = [-qr.i, -qr.j, -qr.k, -qr.w];
    let mut t2 = [0.0; 6];
    c.step(&state, &r, &mut t2).expect("step");
    for i in 0..6 {
        assert!((t1[i] - t2[i]).abs() < 1e-12);
    }
}

#[test]
fn measured_velocity_matches_finite_difference_of_positions() {
    let mut c = Controller::new(&ControllerConfig::default(), arm()).expect("ctl");
    let q = [0.3, -1.2, 1.4, -0.9, -1.2, 0.5];
    let qd = [0.4, -0.3, 0.5, 0.2, -0.6, 0.9];
    let v = c.measure(&js(&q, &qd, 0.0)).expect("measure").velocity;
    let eps = 1e-6;
    let shifted = |s: f64| {
        let qs: Vec<f64> = q.iter().zip(&qd).map(|(a, b)| a + s * b).collect();
        js(&qs, &[0.0; 6], 1.0)
    };
    let mut c2 = Controller::new(&ControllerConfig::default(), arm()).expect("ctl");
    let pp = c2.measure(&shifted(eps)).expect("measure").position;
    let pm = c2.measure(&shifted(-eps)).expect("measure").position;
    for k in 0..3 {
        let fd = (pp[k] - pm[k]) / (2.0 * eps);
        assert!((v[k] - fd).abs() < 1e-7, "axis {k}: {} vs {fd}", v[k]);
    }
}

mod feed_forward;
mod observer;
