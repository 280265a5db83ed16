//! The plant that is not the model: payload, scaled links, Coulomb friction,
//! a second URDF. Truth: the shipped URDF edited by hand, closed-form motions
//! (a pushed gantry carrying a payload, a joint braked by smooth Coulomb
//! friction, its creep velocity), the energy balance, RK4's convergence order.

use super::*;

fn arm6_text() -> String {
    std::fs::read_to_string(ARM_URDF).expect("urdf text")
}

/// `xml` with `p` as the `<inertial>` of the tip link `tool0`.
fn with_tool_inertial(xml: &str, p: &Inertial) -> String {
    let [ixx, ixy, ixz, iyy, iyz, izz] = p.inertia;
    let [x, y, z] = p.com;
    let tool = format!(
        r#"<link name="tool0"><inertial><origin xyz="{x} {y} {z}" rpy="0 0 0"/><mass value="{}"/>
        <inertia ixx="{ixx}" ixy="{ixy}" ixz="{ixz}" iyy="{iyy}" iyz="{iyz}" izz="{izz}"/></inertial></link>"#,
        p.mass
    );
    let out = xml.replace(r#"<link name="tool0"/>"#, &tool);
    assert_ne!(out, xml, "tool0 not found");
    out
}

const PAYLOAD: Inertial = Inertial {
    mass: 0.8,
    com: [0.01, -0.02, 0.05],
    inertia: [0.002, 0.0001, 0.0, 0.003, -0.0002, 0.0015],
};
const TAU: [f64; 6] = [2.0, -10.0, 5.0, 0.5, -0.3, 0.2];

/// `steps` steps of `TAU` from home; the final state.
fn run(cfg: &SimConfig, model: RobotModel, steps: usize) -> JointState {
    let mut sim = Sim::new(cfg, model).expect("sim");
    for _ in 0..steps {
        sim.step(&TAU).expect("step");
    }
    sim.state().clone()
}

fn free(q0: &[f64]) -> SimConfig {
    SimConfig {
        enforce_joint_limits: false,
        qd0: vec![0.5, -0.4, 0.3, 0.8, -0.6, 1.0],
        ..SimConfig::with_q0(q0)
    }
}

fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).fold(0.0, |m, (x, y)| m.max((x - y).abs()))
}

#[test]
fn payload_equals_a_plant_urdf_with_the_payload_on_the_tip_link() {
    let home = dtp_robot::arm6::HOME_Q;
    let text = with_tool_inertial(&arm6_text(), &PAYLOAD);
    let by_payload = run(
        &SimConfig {
            payload: PAYLOAD,
            ..free(&home)
        },
        arm(),
        300,
    );
    // The same URDF as text in `plant_urdf`, and as the model handed in.
    let by_text = run(
        &SimConfig {
            plant_urdf: text.clone(),
            ..free(&home)
        },
        arm(),
        300,
    );
    let direct = run(
        &free(&home),
        RobotModel::from_urdf_str(&text, "base_link", "tool0").expect("urdf"),
        300,
    );
    assert_eq!(by_text, direct);
    let (dq, dv) = (
        max_diff(&by_payload.q, &direct.q),
        max_diff(&by_payload.qd, &direct.qd),
    );
    assert!(
        dq < 1e-11 && dv < 1e-9,
        "payload vs URDF: {dq} rad, {dv} rad/s"
    );
    // ... and it matters: without the payload the arm is 0.3 s elsewhere.
    let nominal = run(&free(&home), arm(), 300);
    assert!(max_diff(&nominal.q, &direct.q) > 1e-3);
}

#[test]
fn scaled_links_equal_a_plant_urdf_with_scaled_inertials() {
    let home = dtp_robot::arm6::HOME_Q;
    let (sm, si) = (1.2, 0.9);
    let xml = arm6_text();
    let forearm = r#"<mass value="2.846"/>
      <inertia ixx="0.0022768" ixy="0" ixz="0" iyy="0.0375823787" iyz="0" izz="0.0375823787"/>"#;
    let scaled = format!(
        r#"<mass value="{}"/>
      <inertia ixx="{}" ixy="0" ixz="0" iyy="{}" iyz="0" izz="{}"/>"#,
        2.846 * sm,
        0.0022768 * si,
        0.0375823787 * si,
        0.0375823787 * si
    );
    assert_eq!(xml.matches(forearm).count(), 1);
    let text = xml.replace(forearm, &scaled);
    let by_scale = run(
        &SimConfig {
            link_mass_scale: vec![1.0, 1.0, sm, 1.0, 1.0, 1.0],
            link_inertia_scale: vec![1.0, 1.0, si, 1.0, 1.0, 1.0],
            ..free(&home)
        },
        arm(),
        300,
    );
    let by_text = run(
        &SimConfig {
            plant_urdf: text,
            ..free(&home)
        },
        arm(),
        300,
    );
    let (dq, dv) = (
        max_diff(&by_scale.q, &by_text.q),
        max_diff(&by_scale.qd, &by_text.qd),
    );
    assert!(
        dq < 1e-11 && dv < 1e-9,
        "scale vs URDF: {dq} rad, {dv} rad/s"
    );
}

#[test]
fn plant_urdf_file_path_is_resolved_from_the_repository_root() {
    let home = dtp_robot::arm6::HOME_Q;
    let by_path = run(
        &SimConfig {
            plant_urdf: ARM_URDF.into(),
            ..free(&home)
        },
        arm(),
        50,
    );
    assert_eq!(by_path, run(&free(&home), arm(), 50));
}

#[test]
fn pushed_gantry_with_payload_and_heavier_link_matches_closed_form() {
    // Zero gravity, the force at the wrist centre where every COM and the
    // payload's lie: (m_axis + m_p) ẍ = F(t). Body 0 (the x carriage, 3 kg)
    // is made twice as heavy, which only the x axis carries.
    let mut model = RobotModel::from_urdf_str(&gantry_urdf(10.0), "world", "tip").expect("urdf");
    model.set_gravity([0.0; 3]);
    let mp = 0.6;
    let cfg = SimConfig {
        payload: Inertial {
            mass: mp,
            com: [0.0; 3],
            inertia: [0.001, 0.0, 0.0, 0.002, 0.0, 0.003],
        },
        link_mass_scale: vec![2.0, 1.0, 1.0, 1.0, 1.0, 1.0],
        ..frictionless(&[0.0; 6])
    };
    let mut sim = Sim::new(&cfg, model).expect("sim");
    let (f, ramp) = ([3.0, -2.0, 1.0], 0.2);
    sim.set_disturbances(&[Disturbance {
        t_start: 0.0,
        t_end: 1.0,
        kind: DisturbanceKind::Push { force: f, ramp },
    }])
    .expect("script");
    let mtot = [7.7 + 3.0 + mp, 4.7 + mp, 2.7 + mp];
    for _ in 0..500 {
        let s = sim.step(&[0.0; 6]).expect("step");
        let t = s.t;
        for ax in 0..3 {
            let a = f[ax] / mtot[ax];
            let x = if t <= ramp {
                a * t.powi(3) / (6.0 * ramp)
            } else {
                let u = t - ramp;
                a * ramp * ramp / 6.0 + a * ramp / 2.0 * u + a * u * u / 2.0
            };
            assert!(
                (s.q[ax] - x).abs() < 1e-12,
                "t {t} ax {ax}: {} vs {x}",
                s.q[ax]
            );
        }
        assert!(s.q[3..].iter().all(|w| w.abs() < 1e-12), "wrist moved");
    }
}

/// Single joint about y, zero gravity: inertia 0.01 + 2 · 0.5² = 0.51 kg·m².
fn braked_joint() -> (RobotModel, f64) {
    let mut model =
        RobotModel::from_urdf_str(&pendulum_urdf(2.0, 0.5, 0.01), "base", "tip").expect("urdf");
    model.set_gravity([0.0; 3]);
    (model, 0.51)
}

#[test]
fn coulomb_friction_brakes_a_joint_as_the_closed_form() {
    // I ω̇ = −τ_c tanh(ω / v_s)  ⇒  sinh(ω / v_s) = sinh(ω₀ / v_s) e^{−τ_c t / (I v_s)}.
    let (model, inertia) = braked_joint();
    let (tc, vs, w0) = (0.5, 0.05, 2.0);
    let cfg = SimConfig {
        coulomb_friction: vec![tc],
        coulomb_velocity: vs,
        qd0: vec![w0],
        ..frictionless(&[0.0])
    };
    let mut sim = Sim::new(&cfg, model).expect("sim");
    let mut max_err: f64 = 0.0;
    for _ in 0..3000 {
        let s = sim.step(&[0.0]).expect("step");
        let w = vs * ((w0 / vs).sinh() * (-tc * s.t / (inertia * vs)).exp()).asinh();
        max_err = max_err.max((s.qd[0] - w).abs());
    }
    eprintln!("Coulomb braking: max |ω − ω_exact| = {max_err:.2e} rad/s over 3 s");
    assert!(max_err < 1e-9, "{max_err}");
    // Stopped after ≈ I ω₀ / τ_c = 2.04 s (the closed form gives 1.7e-10 rad/s at 3 s).
    assert!(sim.state().qd[0].abs() < 1e-9);
}

#[test]
fn torque_below_coulomb_level_creeps_at_the_smooth_models_velocity() {
    // Steady state τ = τ_c tanh(ω / v_s): ω = v_s atanh(τ / τ_c), both integrators
    // (the semi-implicit one also where RK4 is refused).
    let (tc, tau) = (0.5, 0.3);
    for (integrator, vs) in [
        (Integrator::Rk4, 0.05),
        (Integrator::SemiImplicitEuler, 0.05),
        (Integrator::SemiImplicitEuler, 2e-4),
    ] {
        let (model, _) = braked_joint();
        let cfg = SimConfig {
            integrator,
            coulomb_friction: vec![tc],
            coulomb_velocity: vs,
            ..frictionless(&[0.0])
        };
        let mut sim = Sim::new(&cfg, model).expect("sim");
        for _ in 0..4000 {
            sim.step(&[tau]).expect("step");
        }
        let want = vs * (tau / tc).atanh();
        let got = sim.state().qd[0];
        assert!(
            (got - want).abs() < 1e-12 * want,
            "{integrator:?} v_s {vs}: {got} vs {want}"
        );
    }
}

#[test]
fn friction_too_stiff_for_the_integrator_is_refused() {
    // h τ_c / (v_s I) = 1e-3 · 0.5 / (2e-4 · 0.51) = 4.9: over RK4's 2.5,
    // under the semi-implicit limit 5; with 4 RK4 substeps 1.2.
    let cfg = |integrator, substeps, vs| SimConfig {
        integrator,
        substeps,
        coulomb_friction: vec![0.5],
        coulomb_velocity: vs,
        ..frictionless(&[0.0])
    };
    let field_of = |c: SimConfig| match Sim::new(&c, braked_joint().0) {
        Err(SimError::InvalidConfig { field, reason }) => {
            eprintln!("{reason}");
            field
        }
        Err(other) => panic!("unexpected {other:?}"),
        Ok(_) => "accepted".to_string(),
    };
    assert_eq!(field_of(cfg(Integrator::Rk4, 1, 2e-4)), "coulomb_velocity");
    assert_eq!(field_of(cfg(Integrator::Rk4, 4, 2e-4)), "accepted");
    assert_eq!(
        field_of(cfg(Integrator::SemiImplicitEuler, 1, 2e-4)),
        "accepted"
    );
    assert_eq!(
        field_of(cfg(Integrator::SemiImplicitEuler, 1, 1e-4)),
        "coulomb_velocity"
    );
}

#[test]
fn friction_only_dissipates_and_the_energy_lost_is_the_work_of_friction() {
    // τ = 0, gravity on, viscous + Coulomb friction, joints free: E = T + U
    // never increases, and E₀ − E(t) = ∫ Σ (b q̇² + τ_c q̇ tanh(q̇ / v_s)) dt.
    let model = arm();
    let pot = UrdfPotential::new(
        ARM_URDF,
        dtp_robot::arm6::BASE_LINK,
        dtp_robot::arm6::TIP_LINK,
    );
    let g = model.gravity();
    let (b, tc, vs) = (0.05, [0.5, 0.5, 0.3, 0.05, 0.05, 0.02], 0.05);
    let cfg = SimConfig {
        coulomb_friction: tc.to_vec(),
        coulomb_velocity: vs,
        qd0: vec![1.0, -1.0, 1.5, 1.0, -1.0, 1.0],
        enforce_joint_limits: false,
        ..SimConfig::with_q0(&dtp_robot::arm6::HOME_Q)
    };
    let mut sim = Sim::new(&cfg, model.clone()).expect("sim");
    let mut d = model.new_data();
    let mut energy = |q: &[f64], qd: &[f64]| {
        let m = model.mass_matrix(&mut d, q).expect("M");
        let v = na::DVector::from_column_slice(qd);
        0.5 * (v.transpose() * m * &v)[(0, 0)] + pot.potential(q, g)
    };
    let power = |qd: &[f64]| -> f64 {
        (0..6)
            .map(|i| b * qd[i] * qd[i] + tc[i] * qd[i] * (qd[i] / vs).tanh())
            .sum()
    };
    let s0 = sim.state().clone();
    let e0 = energy(&s0.q, &s0.qd);
    let (mut e_prev, mut p_prev, mut work) = (e0, power(&s0.qd), 0.0);
    let mut max_rise: f64 = 0.0;
    for _ in 0..5000 {
        let s = sim.step(&[0.0; 6]).expect("step").clone();
        let e = energy(&s.q, &s.qd);
        let p = power(&s.qd);
        work += 0.5 * (p + p_prev) * sim.dt();
        max_rise = max_rise.max(e - e_prev);
        e_prev = e;
        p_prev = p;
    }
    let lost = e0 - e_prev;
    eprintln!(
        "friction: E0 {e0:.3} J, lost {lost:.4} J, friction work {work:.4} J (diff {:.1e} J), max rise per step {max_rise:.1e} J",
        lost - work
    );
    assert!(lost > 1.0, "too little dissipation to test: {lost}");
    assert!(max_rise < 1e-9, "energy rose by {max_rise} J in a step");
    assert!((lost - work).abs() < 1e-5 * work, "{lost} vs {work}");
}

#[test]
fn rk4_keeps_its_order_with_every_mismatch_on() {
    let cfg = |substeps| SimConfig {
        substeps,
        payload: PAYLOAD,
        link_mass_scale: vec![1.0, 1.1, 0.9, 1.2, 1.0, 0.8],
        link_inertia_scale: vec![1.0, 1.2, 0.9, 1.0, 1.1, 1.0],
        coulomb_friction: vec![1.0, 1.5, 0.8, 0.1, 0.1, 0.03],
        ..free(&dtp_robot::arm6::HOME_Q)
    };
    let truth = run(&cfg(64), arm(), 200);
    let errs: Vec<f64> = [1, 2, 4]
        .iter()
        .map(|s| max_diff(&run(&cfg(*s), arm(), 200).q, &truth.q))
        .collect();
    eprintln!("RK4 with mismatch: error vs 64 substeps after 0.2 s: {errs:?}");
    assert!(
        errs[0] / errs[1] > 10.0 && errs[1] / errs[2] > 10.0,
        "{errs:?}"
    );
}

#[test]
fn default_mismatch_fields_change_nothing_bit_for_bit() {
    let explicit = SimConfig {
        coulomb_friction: vec![0.0; 6],
        coulomb_velocity: 0.02,
        link_mass_scale: vec![1.0; 6],
        link_inertia_scale: vec![1.0; 6],
        payload: Inertial::default(),
        ..SimConfig::with_q0(&dtp_robot::arm6::HOME_Q)
    };
    for integrator in [Integrator::Rk4, Integrator::SemiImplicitEuler] {
        let hold = [Disturbance {
            t_start: 0.1,
            t_end: 0.3,
            kind: DisturbanceKind::hold(2e4, 300.0),
        }];
        let base = SimConfig {
            integrator,
            ..SimConfig::with_q0(&dtp_robot::arm6::HOME_Q)
        };
        let mut a = Sim::new(&base, arm()).expect("sim");
        let mut b = Sim::new(
            &SimConfig {
                integrator,
                ..explicit.clone()
            },
            arm(),
        )
        .expect("sim");
        a.set_disturbances(&hold).expect("script");
        b.set_disturbances(&hold).expect("script");
        for _ in 0..500 {
            assert_eq!(a.step(&TAU).expect("a"), b.step(&TAU).expect("b"));
        }
    }
}

#[test]
fn mismatch_config_validation_names_the_field() {
    let field_of = |c: SimConfig| match Sim::new(&c, arm()) {
        Err(SimError::InvalidConfig { field, .. }) => field,
        other => panic!("expected an invalid config, got {:?}", other.err()),
    };
    let base = || SimConfig::with_q0(&dtp_robot::arm6::HOME_Q);
    let p = |mass, inertia| Inertial {
        mass,
        com: [0.0; 3],
        inertia,
    };
    let cases: Vec<(SimConfig, &str)> = vec![
        (
            SimConfig {
                coulomb_friction: vec![0.0, 0.0, -0.1, 0.0, 0.0, 0.0],
                ..base()
            },
            "coulomb_friction[2]",
        ),
        (
            SimConfig {
                coulomb_friction: vec![0.1; 5],
                ..base()
            },
            "coulomb_friction",
        ),
        (
            SimConfig {
                coulomb_velocity: 0.0,
                ..base()
            },
            "coulomb_velocity",
        ),
        (
            SimConfig {
                link_mass_scale: vec![1.0, 0.0, 1.0, 1.0, 1.0, 1.0],
                ..base()
            },
            "link_mass_scale[1]",
        ),
        (
            SimConfig {
                link_inertia_scale: vec![1.0, 1.0, 1.0, 1.0, 1.0, f64::NAN],
                ..base()
            },
            "link_inertia_scale[5]",
        ),
        (
            SimConfig {
                payload: p(-0.5, [0.0; 6]),
                ..base()
            },
            "payload.mass",
        ),
        (
            SimConfig {
                payload: p(0.5, [0.01, 0.0, 0.0, -0.01, 0.0, 0.01]),
                ..base()
            },
            "payload.inertia",
        ),
        (
            SimConfig {
                plant_urdf: "no/such/plant.urdf".into(),
                ..base()
            },
            "plant_urdf",
        ),
        (
            SimConfig {
                plant_urdf: "<robot name='broken'".into(),
                ..base()
            },
            "plant_urdf",
        ),
        (
            SimConfig {
                // a 1-joint arm with the same link names
                plant_urdf: r#"<robot name="short"><link name="base_link"/>
                  <link name="tool0"><inertial><mass value="1"/>
                  <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
                  <joint name="j" type="continuous"><parent link="base_link"/><child link="tool0"/>
                  <axis xyz="0 0 1"/></joint></robot>"#
                    .into(),
                ..base()
            },
            "plant_urdf",
        ),
        (
            SimConfig {
                // RK4 at 1 ms cannot stick 0.5 N·m on the 2.6e-4 kg·m² flange at v_s = 1 mm/s.
                coulomb_friction: vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.5],
                coulomb_velocity: 0.001,
                ..base()
            },
            "coulomb_velocity",
        ),
    ];
    for (c, want) in cases {
        assert_eq!(field_of(c), want);
    }
}

#[test]
fn mismatch_config_parses_from_json() {
    let c: SimConfig = serde_json::from_str(
        r#"{"payload": {"mass": 0.5, "com": [0, 0, 0.05]},
            "coulomb_friction": [1, 1, 1, 0.1, 0.1, 0.1],
            "link_mass_scale": [1, 1.1, 1, 1, 1, 1]}"#,
    )
    .expect("parse");
    assert_eq!(c.payload.mass, 0.5);
    assert_eq!(c.payload.inertia, [0.0; 6]);
    assert_eq!(c.coulomb_velocity, DEFAULT_COULOMB_VELOCITY);
    assert!(c.link_inertia_scale.is_empty() && c.plant_urdf.is_empty());
    assert!(serde_json::from_str::<SimConfig>(r#"{"payload": {"mas": 1}}"#).is_err());
    // A config written out reads back the same (the peers exchange it as JSON).
    let text = serde_json::to_string(&c).expect("write");
    assert_eq!(serde_json::from_str::<SimConfig>(&text).expect("read"), c);
}

/// The Rust and the Python simulator (tests/python/test_pysim_mismatch.py)
/// must agree on these numbers: the shipped arm with every mismatch on,
/// 200 RK4 steps of `TAU` from home at rest.
pub(crate) const CROSS_CHECK_Q: [f64; 6] = [
    0.003239146908188241,
    -1.2933401269341462,
    2.4314475677335294,
    -2.5609814991683697,
    -1.6810699273968464,
    0.26446132789545523,
];
pub(crate) const CROSS_CHECK_QD: [f64; 6] = [
    0.06670818257276073,
    1.6826111126710022,
    3.5208375413388833,
    -1.8051972305543678,
    -0.9772283194128615,
    0.7089508890005194,
];

#[test]
fn cross_check_numbers_shared_with_the_python_simulator() {
    let cfg = SimConfig {
        payload: PAYLOAD,
        link_mass_scale: vec![1.0, 1.1, 0.9, 1.2, 1.0, 0.8],
        link_inertia_scale: vec![1.0, 1.2, 0.9, 1.0, 1.1, 1.0],
        coulomb_friction: vec![1.0, 1.5, 0.8, 0.1, 0.1, 0.03],
        coulomb_velocity: 0.05,
        ..SimConfig::with_q0(&dtp_robot::arm6::HOME_Q)
    };
    let s = run(&cfg, arm(), 200);
    eprintln!("cross check: q {:?}\n qd {:?}", s.q, s.qd);
    assert!(max_diff(&s.q, &CROSS_CHECK_Q) < 1e-12, "{:?}", s.q);
    assert!(max_diff(&s.qd, &CROSS_CHECK_QD) < 1e-11, "{:?}", s.qd);
}
