//! Simulator tests against independent truth: closed-form pendulum period,
//! exact discrete solution of a pushed point mass, energy from the URDF masses
//! (own forward kinematics, not the robot crate's), spring-damper law.
#![allow(clippy::type_complexity)]

use super::*;
use dtp_controller::{Controller, ControllerConfig};
use dtp_interfaces::Reference;

const ARM_URDF: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../urdf/dtp_arm6.urdf");

/// Physical pendulum about y: COM at distance `l` below the joint.
fn pendulum_urdf(m: f64, l: f64, iyy: f64) -> String {
    format!(
        r#"<?xml version="1.0"?>
<robot name="pendulum">
  <link name="base"/>
  <link name="bob">
    <inertial><origin xyz="0 0 {nl}" rpy="0 0 0"/><mass value="{m}"/>
      <inertia ixx="{iyy}" ixy="0" ixz="0" iyy="{iyy}" iyz="0" izz="{iyy}"/></inertial>
  </link>
  <link name="tip"/>
  <joint name="hinge" type="continuous">
    <parent link="base"/><child link="bob"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit effort="100" velocity="10"/>
  </joint>
  <joint name="tip_joint" type="fixed">
    <parent link="bob"/><child link="tip"/><origin xyz="0 0 {nl}" rpy="0 0 0"/>
  </joint>
</robot>"#,
        nl = -l
    )
}

/// Cartesian gantry (x, y, z prismatic) carrying a spherical wrist whose
/// bodies all have their COM at the wrist centre = tip. Prismatic limits ±`lim`.
pub(crate) fn gantry_urdf(lim: f64) -> String {
    let mut s =
        String::from("<?xml version=\"1.0\"?>\n<robot name=\"gantry\">\n<link name=\"world\"/>\n");
    let masses = [3.0, 2.0, 1.5, 0.5, 0.4, 0.3];
    let inertia = [
        (0.01, 0.01, 0.01),
        (0.01, 0.01, 0.01),
        (0.01, 0.01, 0.01),
        (0.004, 0.003, 0.002),
        (0.003, 0.005, 0.002),
        (0.002, 0.003, 0.006),
    ];
    for i in 0..6 {
        let (ixx, iyy, izz) = inertia[i];
        s += &format!(
            "<link name=\"l{i}\"><inertial><origin xyz=\"0 0 0\" rpy=\"0 0 0\"/><mass value=\"{}\"/>\
             <inertia ixx=\"{ixx}\" ixy=\"0\" ixz=\"0\" iyy=\"{iyy}\" iyz=\"0\" izz=\"{izz}\"/></inertial></link>\n",
            masses[i]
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
        let (kind, lo, hi, eff) = if i < 3 {
            ("prismatic", -lim, lim, 50.0)
        } else {
            ("revolute", -3.0, 3.0, 10.0)
        };
        s += &format!(
            "<joint name=\"j{i}\" type=\"{kind}\"><parent link=\"{parent}\"/><child link=\"l{i}\"/>\
             <origin xyz=\"0 0 0\" rpy=\"0 0 0\"/><axis xyz=\"{}\"/>\
             <limit lower=\"{lo}\" upper=\"{hi}\" effort=\"{eff}\" velocity=\"10\"/></joint>\n",
            axes[i % 3]
        );
    }
    s += "<joint name=\"jt\" type=\"fixed\"><parent link=\"l5\"/><child link=\"tip\"/><origin xyz=\"0 0 0\" rpy=\"0 0 0\"/></joint>\n</robot>\n";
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

fn frictionless(q0: &[f64]) -> SimConfig {
    SimConfig {
        viscous_friction: vec![0.0; q0.len()],
        ..SimConfig::with_q0(q0)
    }
}

/// Complete elliptic integral of the first kind K(k) by the AGM.
fn ellip_k(k: f64) -> f64 {
    let (mut a, mut b) = (1.0, (1.0 - k * k).sqrt());
    for _ in 0..30 {
        let (an, bn) = ((a + b) / 2.0, (a * b).sqrt());
        a = an;
        b = bn;
    }
    std::f64::consts::PI / (2.0 * a)
}

#[test]
fn pendulum_period_matches_elliptic_integral() {
    let (m, l, iyy) = (2.0, 0.5, 0.01);
    let model = RobotModel::from_urdf_str(&pendulum_urdf(m, l, iyy), "base", "tip").expect("urdf");
    let g = {
        let g = model.gravity();
        (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt()
    };
    let theta0 = 1.0;
    let mut sim = Sim::new(&frictionless(&[theta0]), model).expect("sim");
    // Period from successive downward crossings of θ = 0 (linear interpolation).
    let mut crossings = Vec::new();
    let mut prev = (0.0, theta0);
    for _ in 0..20_000 {
        let s = sim.step(&[0.0]).expect("step");
        let cur = (s.t, s.q[0]);
        if prev.1 > 0.0 && cur.1 <= 0.0 {
            crossings.push(prev.0 + (cur.0 - prev.0) * prev.1 / (prev.1 - cur.1));
        }
        prev = cur;
    }
    assert!(crossings.len() >= 5, "{crossings:?}");
    let periods: Vec<f64> = crossings.windows(2).map(|w| w[1] - w[0]).collect();
    let ip = iyy + m * l * l;
    let exact = 4.0 * (ip / (m * g * l)).sqrt() * ellip_k((theta0 / 2.0).sin());
    for p in &periods {
        assert!(
            (p - exact).abs() / exact < 1e-4,
            "period {p} vs exact {exact}"
        );
    }
    // Amplitude preserved (no numerical damping): the first maximum after many swings.
    let max_late = {
        let mut mx: f64 = 0.0;
        for _ in 0..3000 {
            mx = mx.max(sim.step(&[0.0]).expect("step").q[0]);
        }
        mx
    };
    assert!((max_late - theta0).abs() < 1e-3, "amplitude {max_late}");
}

#[test]
fn pushed_point_mass_matches_closed_form_motion() {
    // Gantry with zero gravity: the x, y, z dynamics are m ẍ = F(t) exactly
    // (J_lin = [I 0], wrist COMs at the tip). F ramps linearly over `ramp`,
    // so x(t) is piecewise cubic/quadratic, which RK4 integrates exactly.
    let mut model = RobotModel::from_urdf_str(&gantry_urdf(10.0), "world", "tip").expect("urdf");
    model.set_gravity([0.0; 3]);
    let mut sim = Sim::new(&frictionless(&[0.0; 6]), model).expect("sim");
    let f = [3.0, -2.0, 1.0];
    let ramp = 0.2;
    sim.set_disturbances(&[Disturbance {
        t_start: 0.0,
        t_end: 1.0,
        kind: DisturbanceKind::Push { force: f, ramp },
    }])
    .expect("script");
    let mtot = [7.7, 4.7, 2.7]; // masses carried by the x, y, z joints
    for _ in 0..500 {
        let s = sim.step(&[0.0; 6]).expect("step");
        let t = s.t;
        for ax in 0..3 {
            let a = f[ax] / mtot[ax];
            let (x, v) = if t <= ramp {
                (a * t.powi(3) / (6.0 * ramp), a * t * t / (2.0 * ramp))
            } else {
                let u = t - ramp;
                (
                    a * ramp * ramp / 6.0 + a * ramp / 2.0 * u + a * u * u / 2.0,
                    a * ramp / 2.0 + a * u,
                )
            };
            assert!(
                (s.q[ax] - x).abs() < 1e-12,
                "t {t} ax {ax}: {} vs {x}",
                s.q[ax]
            );
            assert!(
                (s.qd[ax] - v).abs() < 1e-12,
                "t {t} ax {ax}: {} vs {v}",
                s.qd[ax]
            );
        }
        for j in 3..6 {
            assert!(s.q[j].abs() < 1e-12, "wrist moved: {:?}", s.q);
        }
    }
}

#[test]
fn semi_implicit_euler_matches_its_exact_discrete_solution() {
    // The same point mass under a step force: semi-implicit Euler gives
    // v_n = a h n, x_n = a h² n (n + 1) / 2 exactly.
    let mut model = RobotModel::from_urdf_str(&gantry_urdf(10.0), "world", "tip").expect("urdf");
    model.set_gravity([0.0; 3]);
    let cfg = SimConfig {
        integrator: Integrator::SemiImplicitEuler,
        ..frictionless(&[0.0; 6])
    };
    let mut sim = Sim::new(&cfg, model).expect("sim");
    let f = [3.0, -2.0, 1.0];
    sim.set_disturbances(&[Disturbance {
        t_start: 0.0,
        t_end: 1.0,
        kind: DisturbanceKind::Push {
            force: f,
            ramp: 0.0,
        },
    }])
    .expect("script");
    let mtot = [7.7, 4.7, 2.7];
    let h = sim.dt();
    for n in 1..=500u32 {
        let s = sim.step(&[0.0; 6]).expect("step");
        let nn = f64::from(n);
        for ax in 0..3 {
            let a = f[ax] / mtot[ax];
            let x = a * h * h * nn * (nn + 1.0) / 2.0;
            assert!(
                (s.q[ax] - x).abs() < 1e-12,
                "n {n} ax {ax}: {} vs {x}",
                s.q[ax]
            );
            assert!((s.qd[ax] - a * h * nn).abs() < 1e-12);
        }
    }
}

#[test]
fn push_force_ramps_as_scripted() {
    let mut sim = Sim::new(&SimConfig::with_q0(&dtp_robot::arm6::HOME_Q), arm()).expect("sim");
    let (ts, te, ramp) = (0.1, 0.4, 0.2);
    let force = [10.0, -5.0, 2.0];
    sim.set_disturbances(&[Disturbance {
        t_start: ts,
        t_end: te,
        kind: DisturbanceKind::Push { force, ramp },
    }])
    .expect("script");
    let mut seen_full = false;
    for _ in 0..600 {
        let g = gravity_comp(&mut sim);
        let s = sim.step(&g).expect("step");
        let t = s.t;
        let factor = if t < ts - 1e-9 || t >= te - 1e-9 {
            0.0
        } else {
            ((t - ts) / ramp).min(1.0)
        };
        seen_full |= factor == 1.0;
        for r in 0..3 {
            assert!(
                (s.interaction_force[r] - factor * force[r]).abs() < 1e-9,
                "t {t}: {:?}",
                s.interaction_force
            );
        }
    }
    assert!(seen_full);
}

/// Gravity compensation torques for the current state (test helper).
fn gravity_comp(sim: &mut Sim) -> Vec<f64> {
    let model = sim.model().clone();
    let mut d = model.new_data();
    model
        .gravity_torques(&mut d, &sim.state().q)
        .expect("g")
        .iter()
        .copied()
        .collect()
}

#[test]
fn hold_keeps_tip_near_anchor_with_spring_damper_force_then_releases() {
    let model = arm();
    let (ts, te, kh, dh) = (0.2, 1.2, 2.0e4, 300.0);
    let mut sim =
        Sim::new(&SimConfig::with_q0(&dtp_robot::arm6::HOME_Q), model.clone()).expect("sim");
    sim.set_disturbances(&[Disturbance {
        t_start: ts,
        t_end: te,
        kind: DisturbanceKind::hold(kh, dh),
    }])
    .expect("script");
    let mut ctl = Controller::new(&ControllerConfig::default(), model.clone()).expect("ctl");
    let ee0 = ctl.measure(sim.state()).expect("measure");
    let pull = 0.05;
    let mut reference = Reference {
        t: 0.0,
        horizon_id: 0,
        position: ee0.position,
        velocity: [0.0; 3],
        acceleration: [0.0; 3],
        quaternion_xyzw: ee0.quaternion_xyzw,
        angular_velocity: [0.0; 3],
        angular_acceleration: [0.0; 3],
        locked: false,
        t_cum: 0.0,
    };
    let mut d = model.new_data();
    let mut tau = vec![0.0; 6];
    let mut anchor_expected = None;
    let mut max_dev: f64 = 0.0;
    let mut late_dev = 0.0;
    for _ in 0..1500 {
        let s = sim.state().clone();
        let t = s.t;
        if (t - ts).abs() < 1e-9 {
            anchor_expected = Some(sim.tip_position());
        }
        // The controller pulls the tip 5 cm along x from t = 0.3 s.
        if t >= 0.3 - 1e-9 {
            reference.position[0] = ee0.position[0] + pull;
        }
        reference.t = t;
        let active = t >= ts - 1e-9 && t < te - 1e-9;
        let p = sim.tip_position();
        if active {
            let a = sim.hold_anchor(0).expect("anchor captured");
            assert_eq!(Some(a), anchor_expected);
            let jac = model.tip_jacobian(&mut d, &s.q).expect("J");
            for r in 0..3 {
                let v: f64 = (0..6).map(|i| jac[(r, i)] * s.qd[i]).sum();
                let law = kh * (a[r] - p[r]) - dh * v;
                assert!(
                    (s.interaction_force[r] - law).abs() < 1e-9 * (1.0 + law.abs()),
                    "t {t}"
                );
            }
            let dev = ((0..3).map(|r| (p[r] - a[r]).powi(2)).sum::<f64>()).sqrt();
            max_dev = max_dev.max(dev);
            if t > 1.0 {
                late_dev = dev;
                // The arm pulls the holder: the environment force opposes +x.
                assert!(s.interaction_force[0] < 0.0);
            }
        } else {
            assert_eq!(s.interaction_force, [0.0; 3], "t {t}");
        }
        ctl.step(&s, &reference, &mut tau).expect("ctl");
        sim.step(&tau).expect("sim");
    }
    // Quasi-static: K_c (Δ − δ) = K_h δ  =>  δ = K_c Δ / (K_c + K_h) ≈ 2.15 mm.
    let expected = 900.0 * pull / (900.0 + kh);
    assert!(
        max_dev < 1.5 * expected,
        "max deviation {max_dev}, expected ~{expected}"
    );
    assert!(
        (late_dev - expected).abs() < 0.15 * expected,
        "late deviation {late_dev} vs {expected}"
    );
    // Release exactly at t_end: the last held state has a force, the next none.
    let mut sim2 =
        Sim::new(&SimConfig::with_q0(&dtp_robot::arm6::HOME_Q), model.clone()).expect("sim");
    sim2.set_disturbances(&[Disturbance {
        t_start: 0.0,
        t_end: 0.5,
        kind: DisturbanceKind::hold(kh, dh),
    }])
    .expect("script");
    for _ in 0..499 {
        sim2.step(&[0.0; 6]).expect("step"); // gravity sags the arm onto the holder
    }
    assert!((sim2.state().t - 0.499).abs() < 1e-12);
    let f = sim2.state().interaction_force;
    assert!(f.iter().map(|x| x * x).sum::<f64>().sqrt() > 1.0, "{f:?}");
    let s = sim2.step(&[0.0; 6]).expect("step");
    assert!((s.t - 0.5).abs() < 1e-12);
    assert_eq!(s.interaction_force, [0.0; 3]);
    // After the release the arm moves towards the reference.
    let x_end = sim.tip_position()[0];
    assert!(x_end - ee0.position[0] > 0.03, "released tip at {x_end}");
}

/// Rotation vector of a rotation matrix (independent of the quaternion
/// code the simulator uses): θ from the trace, the axis from the skew part.
fn matrix_log(r: &na::Matrix3<f64>) -> [f64; 3] {
    let c = ((r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
    let th = c.acos();
    let k = if th < 1e-9 {
        0.5
    } else {
        th / (2.0 * th.sin())
    };
    [
        k * (r[(2, 1)] - r[(1, 2)]),
        k * (r[(0, 2)] - r[(2, 0)]),
        k * (r[(1, 0)] - r[(0, 1)]),
    ]
}

/// A hold of the orientation: the moment is `K_r log(q_a q⁻¹) − D_r ω`
/// (checked against a matrix logarithm and `J_ω q̇`), the tool twists by the
/// quasi-static share `K_c θ / (K_c + K_r)` of a turning reference, and is
/// free again from `t_end`. With zero rotational gains the run is bit for bit
/// the position-only hold's.
#[test]
fn hold_of_the_orientation_applies_its_moment_and_releases() {
    let model = arm();
    let (ts, te, kh, dh, kr, dr) = (0.2, 1.2, 2.0e4, 300.0, 300.0, 0.3);
    let run = |kind: DisturbanceKind, turn: f64, law: bool| {
        let mut sim =
            Sim::new(&SimConfig::with_q0(&dtp_robot::arm6::HOME_Q), model.clone()).expect("sim");
        sim.set_disturbances(&[Disturbance {
            t_start: ts,
            t_end: te,
            kind,
        }])
        .expect("script");
        let mut ctl = Controller::new(&ControllerConfig::default(), model.clone()).expect("ctl");
        let ee0 = ctl.measure(sim.state()).expect("measure");
        let q0 = na::UnitQuaternion::from_quaternion(na::Quaternion::new(
            ee0.quaternion_xyzw[3],
            ee0.quaternion_xyzw[0],
            ee0.quaternion_xyzw[1],
            ee0.quaternion_xyzw[2],
        ));
        // Turn about the tool's own z axis (body frame) from t = 0.3 s.
        let q_ref = q0 * na::UnitQuaternion::from_axis_angle(&na::Vector3::z_axis(), turn);
        let mut reference = Reference::holding(&ee0);
        let mut d = model.new_data();
        let mut tau = vec![0.0; 6];
        let mut states = Vec::new();
        let mut late_twist = 0.0;
        for _ in 0..2500 {
            let s = sim.state().clone();
            let t = s.t;
            if t >= 0.3 - 1e-9 {
                let q = q_ref.quaternion();
                reference.quaternion_xyzw = [q.i, q.j, q.k, q.w];
            }
            let active = t >= ts - 1e-9 && t < te - 1e-9;
            let pose = model.tip_pose(&mut d, &s.q).expect("pose");
            if active && law {
                let qa = sim.hold_anchor_orientation(0).expect("anchor");
                let qa = na::UnitQuaternion::from_quaternion(na::Quaternion::new(
                    qa[3], qa[0], qa[1], qa[2],
                ));
                let rerr = qa.to_rotation_matrix().matrix()
                    * pose.rotation.to_rotation_matrix().matrix().transpose();
                let e = matrix_log(&rerr);
                let jac = model.tip_jacobian(&mut d, &s.q).expect("J");
                for r in 0..3 {
                    let w: f64 = (0..6).map(|i| jac[(r + 3, i)] * s.qd[i]).sum();
                    let law = kr * e[r] - dr * w;
                    assert!(
                        (s.interaction_torque[r] - law).abs() < 1e-9 * (1.0 + law.abs()),
                        "t {t}: {} vs {law}",
                        s.interaction_torque[r]
                    );
                }
                if t > 1.0 {
                    late_twist = (qa.inverse() * pose.rotation).angle();
                }
            } else if !active {
                assert_eq!(s.interaction_torque, [0.0; 3], "t {t}");
            }
            states.push(s.clone());
            ctl.step(&s, &reference, &mut tau).expect("ctl");
            sim.step(&tau).expect("sim");
        }
        let end = model
            .tip_pose(&mut d, &sim.state().q)
            .expect("pose")
            .rotation;
        (states, late_twist, end.angle_to(&q_ref))
    };
    let turn = 0.1;
    let rot_hold = DisturbanceKind::Hold {
        stiffness: kh,
        damping: dh,
        rot_stiffness: Some(kr),
        rot_damping: Some(dr),
    };
    let (_, twist, end_err) = run(rot_hold, turn, true);
    let expected = 150.0 * turn / (150.0 + kr);
    assert!(
        (twist - expected).abs() < 0.15 * expected,
        "held twist {twist} rad, expected ~{expected}"
    );
    assert!(
        end_err < 1e-3,
        "after the release the tool turns to the reference ({end_err} rad left)"
    );
    // Zero rotational gains: the position-only hold, bit for bit.
    let zero = DisturbanceKind::Hold {
        stiffness: kh,
        damping: dh,
        rot_stiffness: Some(0.0),
        rot_damping: None,
    };
    let (a, _, _) = run(zero, turn, false);
    let (b, _, _) = run(DisturbanceKind::hold(kh, dh), turn, false);
    assert_eq!(a, b);
    assert!(a.iter().all(|s| s.interaction_torque == [0.0; 3]));
}

#[test]
fn torque_saturates_at_effort_limits() {
    let mut model = RobotModel::from_urdf_str(&gantry_urdf(10.0), "world", "tip").expect("urdf");
    model.set_gravity([0.0; 3]);
    let mut sim = Sim::new(&frictionless(&[0.0; 6]), model).expect("sim");
    let s = sim.step(&[1e6, -1e6, 20.0, 1e3, -1e3, 5.0]).expect("step");
    assert_eq!(s.tau[..], [50.0, -50.0, 20.0, 10.0, -10.0, 5.0]);
    // x accelerated by exactly the saturated force.
    assert!((s.qd[0] - 0.001 * 50.0 / 7.7).abs() < 1e-12);
}

#[test]
fn joint_limit_is_an_inelastic_stop() {
    let mut model = RobotModel::from_urdf_str(&gantry_urdf(0.1), "world", "tip").expect("urdf");
    model.set_gravity([0.0; 3]);
    let mut sim = Sim::new(&frictionless(&[0.0; 6]), model).expect("sim");
    let mut hit = false;
    for _ in 0..2000 {
        let s = sim.step(&[40.0, -40.0, 0.0, 0.0, 0.0, 0.0]).expect("step");
        assert!(s.q[0] <= 0.1 && s.q[1] >= -0.1, "{:?}", s.q);
        if s.q[0] == 0.1 {
            hit = true;
            assert_eq!(s.qd[0], 0.0);
        }
    }
    assert!(hit);
    // Pulling back out of the limit works.
    let s = sim.step(&[-40.0, 40.0, 0.0, 0.0, 0.0, 0.0]).expect("step");
    assert!(s.q[0] < 0.1 && s.qd[0] < 0.0);
}

#[test]
fn bad_commands_are_errors_and_leave_state_intact() {
    let mut sim = Sim::new(&SimConfig::with_q0(&dtp_robot::arm6::HOME_Q), arm()).expect("sim");
    sim.step(&[0.0; 6]).expect("step");
    let before = sim.state().clone();
    assert!(matches!(
        sim.step(&[0.0; 5]),
        Err(SimError::SizeMismatch {
            got: 5,
            expected: 6,
            ..
        })
    ));
    assert!(matches!(
        sim.step(&[0.0, 0.0, f64::NAN, 0.0, 0.0, 0.0]),
        Err(SimError::NonFinite { index: 2, .. })
    ));
    assert!(sim.step(&[f64::INFINITY; 6]).is_err());
    assert_eq!(sim.state(), &before);
}

#[test]
fn config_and_script_validation_name_the_field() {
    let field_of = |e: SimError| match e {
        SimError::InvalidConfig { field, .. } => field,
        other => panic!("unexpected {other:?}"),
    };
    let c = SimConfig {
        dt: 0.0,
        ..SimConfig::default()
    };
    assert_eq!(field_of(c.validate(6).expect_err("dt")), "dt");
    let c = SimConfig {
        viscous_friction: vec![0.1, -1.0, 0.0, 0.0, 0.0, 0.0],
        ..SimConfig::default()
    };
    assert_eq!(
        field_of(c.validate(6).expect_err("friction")),
        "viscous_friction[1]"
    );
    let c = SimConfig {
        q0: vec![0.0; 5],
        ..SimConfig::default()
    };
    assert_eq!(field_of(c.validate(6).expect_err("q0")), "q0");
    let c = SimConfig {
        qd0: vec![f64::NAN; 6],
        ..SimConfig::default()
    };
    assert_eq!(field_of(c.validate(6).expect_err("qd0")), "qd0[0]");
    let c = SimConfig {
        substeps: 0,
        ..SimConfig::default()
    };
    assert_eq!(field_of(c.validate(6).expect_err("substeps")), "substeps");
    let mut q0 = dtp_robot::arm6::HOME_Q.to_vec();
    q0[2] = 4.0; // elbow limit is ±π
    assert_eq!(
        field_of(
            Sim::new(&SimConfig::with_q0(&q0), arm())
                .err()
                .expect("limit")
        ),
        "q0[2]"
    );

    let mut sim = Sim::new(&SimConfig::with_q0(&dtp_robot::arm6::HOME_Q), arm()).expect("sim");
    let hold = |k: f64, d: f64| DisturbanceKind::hold(k, d);
    let cases: [(Disturbance, &str); 6] = [
        (
            Disturbance {
                t_start: 1.0,
                t_end: 1.0,
                kind: hold(1.0, 1.0),
            },
            "t_end",
        ),
        (
            Disturbance {
                t_start: f64::NAN,
                t_end: 1.0,
                kind: hold(1.0, 1.0),
            },
            "t_start",
        ),
        (
            Disturbance {
                t_start: 0.0,
                t_end: 1.0,
                kind: hold(-1.0, 1.0),
            },
            "stiffness",
        ),
        (
            Disturbance {
                t_start: 0.0,
                t_end: 1.0,
                kind: hold(1.0, f64::INFINITY),
            },
            "damping",
        ),
        (
            Disturbance {
                t_start: 0.0,
                t_end: 1.0,
                kind: DisturbanceKind::Push {
                    force: [0.0, f64::NAN, 0.0],
                    ramp: 0.0,
                },
            },
            "force",
        ),
        (
            Disturbance {
                t_start: 0.0,
                t_end: 1.0,
                kind: DisturbanceKind::Push {
                    force: [0.0; 3],
                    ramp: -0.1,
                },
            },
            "ramp",
        ),
    ];
    for (d, want) in cases {
        let ok = Disturbance {
            t_start: 0.0,
            t_end: 1.0,
            kind: hold(1.0, 1.0),
        };
        match sim.set_disturbances(&[ok, d]) {
            Err(SimError::InvalidDisturbance {
                index: 1, field, ..
            }) => assert_eq!(field, want),
            other => panic!("expected error on {want}, got {other:?}"),
        }
    }
}

/// Independent forward kinematics from the URDF text (urdf-rs, own
/// composition of joint transforms): potential energy −Σ mᵢ g·cᵢ of the links
/// on the base→tip path.
struct UrdfPotential {
    /// Per joint from the base: origin, axis, moving?, prismatic?, child link (mass, com).
    joints: Vec<(
        na::Isometry3<f64>,
        na::Vector3<f64>,
        bool,
        bool,
        f64,
        na::Vector3<f64>,
    )>,
}

impl UrdfPotential {
    fn new(path: &str, base: &str, tip: &str) -> Self {
        let robot = urdf_rs::read_file(path).expect("urdf-rs");
        let mut chain = Vec::new();
        let mut link = tip.to_string();
        while link != base {
            let j = robot
                .joints
                .iter()
                .find(|j| j.child.link == link)
                .expect("parent joint");
            chain.push(j.clone());
            link = j.parent.link.clone();
        }
        chain.reverse();
        let joints = chain
            .iter()
            .map(|j| {
                let o = &j.origin;
                let iso = na::Isometry3::from_parts(
                    na::Translation3::new(o.xyz[0], o.xyz[1], o.xyz[2]),
                    na::UnitQuaternion::from_euler_angles(o.rpy[0], o.rpy[1], o.rpy[2]),
                );
                let axis = na::Vector3::new(j.axis.xyz[0], j.axis.xyz[1], j.axis.xyz[2]);
                let moving = !matches!(j.joint_type, urdf_rs::JointType::Fixed);
                let prismatic = matches!(j.joint_type, urdf_rs::JointType::Prismatic);
                let l = robot
                    .links
                    .iter()
                    .find(|l| l.name == j.child.link)
                    .expect("link");
                let c = &l.inertial.origin.xyz;
                (
                    iso,
                    axis,
                    moving,
                    prismatic,
                    l.inertial.mass.value,
                    na::Vector3::new(c[0], c[1], c[2]),
                )
            })
            .collect();
        Self { joints }
    }

    fn potential(&self, q: &[f64], g: [f64; 3]) -> f64 {
        let g = na::Vector3::new(g[0], g[1], g[2]);
        let mut t = na::Isometry3::identity();
        let mut qi = 0;
        let mut u = 0.0;
        for (origin, axis, moving, prismatic, mass, com) in &self.joints {
            t *= origin;
            if *moving {
                let motion = if *prismatic {
                    na::Isometry3::translation(axis.x * q[qi], axis.y * q[qi], axis.z * q[qi])
                } else {
                    na::Isometry3::rotation(axis.normalize() * q[qi])
                };
                t *= motion;
                qi += 1;
            }
            let c = t * na::Point3::from(*com);
            u -= mass * g.dot(&c.coords);
        }
        u
    }
}

/// Stable (hanging) equilibrium of the shipped arm, found by letting it settle
/// from home under heavy friction.
fn hanging_equilibrium(model: &RobotModel) -> Vec<f64> {
    let cfg = SimConfig {
        viscous_friction: vec![3.0, 3.0, 3.0, 0.05, 0.05, 0.05],
        enforce_joint_limits: false,
        ..SimConfig::with_q0(&dtp_robot::arm6::HOME_Q)
    };
    let mut sim = Sim::new(&cfg, model.clone()).expect("sim");
    for _ in 0..40_000 {
        sim.step(&[0.0; 6]).expect("step");
    }
    let s = sim.state();
    assert!(
        s.qd.iter().all(|v| v.abs() < 1e-3),
        "not settled: {:?}",
        s.qd
    );
    s.q.to_vec()
}

#[test]
fn energy_drift_free_motion() {
    // τ = 0, no friction, no joint stops, 60 s of large swings about the
    // hanging equilibrium (every joint moving, ~2.5 J of kinetic energy at the
    // bottom, joint speeds 3–4.5 rad/s). Potential energy from the URDF masses by independent FK.
    let model = arm();
    let g = model.gravity();
    let pot = UrdfPotential::new(
        ARM_URDF,
        dtp_robot::arm6::BASE_LINK,
        dtp_robot::arm6::TIP_LINK,
    );
    let q_eq = hanging_equilibrium(&model);
    let cfg = SimConfig {
        qd0: vec![3.0, -3.0, 4.5, 4.0, -4.0, 4.0],
        enforce_joint_limits: false,
        ..frictionless(&q_eq)
    };
    let mut sim = Sim::new(&cfg, model.clone()).expect("sim");
    let mut d = model.new_data();
    let mut energy = |q: &[f64], qd: &[f64]| {
        let m = model.mass_matrix(&mut d, q).expect("M");
        let v = na::DVector::from_column_slice(qd);
        let ke = 0.5 * (v.transpose() * m * &v)[(0, 0)];
        (ke, ke + pot.potential(q, g))
    };
    let (ke0, e0) = energy(&sim.state().q, &sim.state().qd);
    let mut max_dev: f64 = 0.0;
    let (mut first, mut last) = (0.0, 0.0);
    for k in 0..60_000 {
        let s = sim.step(&[0.0; 6]).expect("step");
        let (q, qd) = (s.q.clone(), s.qd.clone());
        let (_, e) = energy(&q, &qd);
        max_dev = max_dev.max((e - e0).abs());
        if k < 5000 {
            first += e / 5000.0;
        } else if k >= 55_000 {
            last += e / 5000.0;
        }
    }
    eprintln!(
        "energy: E0 = {e0:.4} J, KE0 = {ke0:.3} J, max |E - E0| = {max_dev:.3e} J, \
         mean(E, last 5 s) - mean(E, first 5 s) = {:.3e} J",
        last - first
    );
    assert!(ke0 > 2.0, "motion too small to be a meaningful test: {ke0}");
    assert!(
        max_dev < 1e-6 * ke0,
        "energy deviation {max_dev} J (KE0 {ke0} J)"
    );
    assert!(
        (last - first).abs() < 1e-6 * ke0,
        "energy drift {} J",
        last - first
    );
}

#[test]
fn energy_conserved_for_pendulum_exactly_known_potential() {
    // Second energy check where the potential is closed form: U = −m g l cos θ.
    let (m, l, iyy) = (2.0, 0.5, 0.01);
    let model = RobotModel::from_urdf_str(&pendulum_urdf(m, l, iyy), "base", "tip").expect("urdf");
    let gn = model.gravity()[2].abs();
    let mut sim = Sim::new(&frictionless(&[2.0]), model).expect("sim");
    let ip = iyy + m * l * l;
    let e = |th: f64, w: f64| 0.5 * ip * w * w - m * gn * l * th.cos();
    let e0 = e(2.0, 0.0);
    let mut max_dev: f64 = 0.0;
    let (mut first, mut last) = (0.0, 0.0);
    for k in 0..60_000 {
        let s = sim.step(&[0.0]).expect("step");
        let ek = e(s.q[0], s.qd[0]);
        max_dev = max_dev.max((ek - e0).abs());
        if k < 5000 {
            first += ek / 5000.0;
        } else if k >= 55_000 {
            last += ek / 5000.0;
        }
    }
    let scale = m * gn * l;
    eprintln!(
        "pendulum: max |E - E0| = {max_dev:.3e} J, drift of the 5 s mean {:.3e} J",
        last - first
    );
    assert!(
        max_dev < 1e-9 * scale,
        "pendulum energy deviation {max_dev}"
    );
    assert!(
        (last - first).abs() < 1e-9 * scale,
        "pendulum energy drift {}",
        last - first
    );
}

#[test]
fn energy_drift_chaotic_free_fall_from_home() {
    // Harder case: τ = 0 from home, the arm falls and tumbles chaotically for
    // 60 s (wrist speeds above 100 rad/s, ~85 J of kinetic energy at peaks).
    let model = arm();
    let g = model.gravity();
    let pot = UrdfPotential::new(
        ARM_URDF,
        dtp_robot::arm6::BASE_LINK,
        dtp_robot::arm6::TIP_LINK,
    );
    let cfg = SimConfig {
        qd0: vec![0.5, -0.3, 0.4, 0.8, -0.6, 1.0],
        enforce_joint_limits: false,
        ..frictionless(&dtp_robot::arm6::HOME_Q)
    };
    let mut sim = Sim::new(&cfg, model.clone()).expect("sim");
    let mut d = model.new_data();
    let mut energy = |q: &[f64], qd: &[f64]| {
        let m = model.mass_matrix(&mut d, q).expect("M");
        let v = na::DVector::from_column_slice(qd);
        (0.5 * (v.transpose() * m * &v)[(0, 0)], pot.potential(q, g))
    };
    let (k0, u0) = energy(&sim.state().q, &sim.state().qd);
    let e0 = k0 + u0;
    let (mut max_dev, mut ke_max) = (0.0f64, 0.0f64);
    for _ in 0..60_000 {
        let s = sim.step(&[0.0; 6]).expect("step");
        let (q, qd) = (s.q.clone(), s.qd.clone());
        let (k, u) = energy(&q, &qd);
        max_dev = max_dev.max((k + u - e0).abs());
        ke_max = ke_max.max(k);
    }
    eprintln!("free fall: E0 = {e0:.4} J, max KE {ke_max:.1} J, max |E - E0| = {max_dev:.3e} J");
    assert!(ke_max > 50.0, "not the violent motion intended: {ke_max}");
    assert!(max_dev < 1e-4 * ke_max, "energy deviation {max_dev} J");
}

#[test]
fn seq_and_time_follow_the_steps() {
    let mut sim = Sim::new(&SimConfig::with_q0(&dtp_robot::arm6::HOME_Q), arm()).expect("sim");
    assert_eq!((sim.state().seq, sim.state().t), (0, 0.0));
    for n in 1..=2500u64 {
        let s = sim.step(&[0.0; 6]).expect("step");
        assert_eq!(s.seq, n);
        assert_eq!(s.t, n as f64 * 0.001);
    }
}

#[test]
fn config_parses_from_json_with_defaults_and_rejects_unknown_fields() {
    let c: SimConfig =
        serde_json::from_str(r#"{"dt": 0.0005, "integrator": "semi_implicit_euler"}"#)
            .expect("parse");
    assert_eq!(c.dt, 0.0005);
    assert_eq!(c.integrator, Integrator::SemiImplicitEuler);
    assert_eq!(c.substeps, 1);
    assert!(c.enforce_joint_limits && c.q0.is_empty());
    assert!(serde_json::from_str::<SimConfig>(r#"{"dtt": 0.001}"#).is_err());
    let d: SimConfig = serde_json::from_str("{}").expect("parse");
    assert_eq!(d, SimConfig::default());
}

/// Runs the controller pulling 5 cm along x against a hold of stiffness `kh`
/// for 2 s; returns the largest tip deviation from the anchor, or the error.
fn pull_against_hold(integrator: Integrator, substeps: u32, kh: f64) -> Result<f64, SimError> {
    let model = arm();
    let cfg = SimConfig {
        integrator,
        substeps,
        ..SimConfig::with_q0(&dtp_robot::arm6::HOME_Q)
    };
    let mut sim = Sim::new(&cfg, model.clone()).expect("sim");
    sim.set_disturbances(&[Disturbance {
        t_start: 0.0,
        t_end: 5.0,
        kind: DisturbanceKind::hold(kh, 0.0),
    }])?;
    let a = sim.hold_anchor(0).expect("anchor at t = 0");
    let mut ctl = Controller::new(&ControllerConfig::default(), model).expect("ctl");
    let ee0 = ctl.measure(sim.state()).expect("measure");
    let mut r = Reference {
        t: 0.0,
        horizon_id: 0,
        position: ee0.position,
        velocity: [0.0; 3],
        acceleration: [0.0; 3],
        quaternion_xyzw: ee0.quaternion_xyzw,
        angular_velocity: [0.0; 3],
        angular_acceleration: [0.0; 3],
        locked: false,
        t_cum: 0.0,
    };
    r.position[0] += 0.05;
    let mut tau = vec![0.0; 6];
    let mut max_dev: f64 = 0.0;
    for _ in 0..2000 {
        ctl.step(sim.state(), &r, &mut tau).expect("ctl");
        sim.step(&tau)?;
        let p = sim.tip_position();
        let dev = ((0..3).map(|k| (p[k] - a[k]).powi(2)).sum::<f64>()).sqrt();
        if !dev.is_finite() {
            return Err(SimError::Diverged { t: sim.state().t });
        }
        max_dev = max_dev.max(dev);
    }
    Ok(max_dev)
}

#[test]
fn very_stiff_hold_is_stable_with_semi_implicit_euler() {
    // 1e7 N/m holder, no holder damping: the quasi-static deviation is
    // K_c Δ / (K_c + K_h) = 4.5 µm. The linearly-implicit scheme holds it at
    // 1 kHz; RK4 needs substeps for such a contact (documented limit).
    let kh = 1e7;
    let expected = 900.0 * 0.05 / (900.0 + kh);
    let dev = pull_against_hold(Integrator::SemiImplicitEuler, 1, kh).expect("stable");
    assert!(
        dev < 2.0 * expected,
        "semi-implicit: deviation {dev} (expected ~{expected})"
    );
    let dev = pull_against_hold(Integrator::Rk4, 4, kh).expect("stable with substeps");
    assert!(
        dev < 2.0 * expected,
        "rk4 x10: deviation {dev} (expected ~{expected})"
    );
    let rk4_plain = pull_against_hold(Integrator::Rk4, 1, kh);
    eprintln!("rk4, 1 substep, 1e7 N/m: {rk4_plain:?}");
    assert!(
        matches!(rk4_plain, Err(SimError::Diverged { .. })),
        "explicit RK4 at h ω > 2.8 should diverge: {rk4_plain:?}"
    );
}

mod props {
    use super::*;
    use proptest::prelude::*;
    use proptest::test_runner::{Config, RngSeed};

    proptest! {
        #![proptest_config(Config {
            cases: 64,
            rng_seed: RngSeed::Fixed(0x516d_5eed),
            failure_persistence: None,
            ..Config::default()
        })]
        /// Random bounded torque sequences: the state stays finite, inside the
        /// joint limits, and the applied torque inside the effort limits.
        #[test]
        fn state_stays_finite_and_within_limits(
            taus in proptest::collection::vec(proptest::array::uniform6(-300.0f64..300.0), 1..40),
        ) {
            let model = arm();
            let joints = model.joints().to_vec();
            let mut sim = Sim::new(&SimConfig::with_q0(&dtp_robot::arm6::HOME_Q), model).expect("sim");
            for tau in &taus {
                for _ in 0..25 {
                    let s = sim.step(tau).expect("step");
                    for (i, j) in joints.iter().enumerate() {
                        prop_assert!(s.q[i].is_finite() && s.qd[i].is_finite());
                        prop_assert!(s.q[i] >= j.lower && s.q[i] <= j.upper);
                        prop_assert!(s.tau[i].abs() <= j.effort_limit);
                    }
                }
            }
        }
    }
}

mod plant;
