//! Unit tests against independent truth: closed-form 2-link and cart-pole
//! dynamics, finite differences, a second algorithm (CRBA vs RNEA, ABA vs
//! Cholesky), and the `k` crate's kinematics.

use super::*;
use na::{DMatrix, DVector};

/// Fixed-seed xorshift generator for reproducible random states.
struct Rng(u64);
impl Rng {
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        lo + (hi - lo) * ((self.0 >> 11) as f64 / (1u64 << 53) as f64)
    }
    fn vec(&mut self, n: usize, lo: f64, hi: f64) -> Vec<f64> {
        (0..n).map(|_| self.uniform(lo, hi)).collect()
    }
}

fn assert_close(a: f64, b: f64, tol: f64, what: &str) {
    assert!(
        (a - b).abs() <= tol * (1.0 + b.abs()),
        "{what}: {a} vs {b} (diff {})",
        (a - b).abs()
    );
}

fn assert_mat_close<R: na::Dim, C: na::Dim, S1, S2>(
    a: &na::Matrix<f64, R, C, S1>,
    b: &na::Matrix<f64, R, C, S2>,
    tol: f64,
    what: &str,
) where
    S1: na::storage::Storage<f64, R, C>,
    S2: na::storage::Storage<f64, R, C>,
{
    assert_eq!(a.shape(), b.shape(), "{what}: shape");
    let scale = 1.0 + b.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    let diff = a
        .iter()
        .zip(b.iter())
        .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
    assert!(diff <= tol * scale, "{what}: max diff {diff}\n{a}\n{b}");
}

fn dv(x: &[f64]) -> DVector<f64> {
    DVector::from_column_slice(x)
}

// ---------------------------------------------------------------- planar 2-link

const L1: f64 = 0.7;
const L2: f64 = 0.5;
const LC1: f64 = 0.3;
const LC2: f64 = 0.2;
const M1: f64 = 2.5;
const M2: f64 = 1.5;
const I1: f64 = 0.11;
const I2: f64 = 0.07;
const G0: f64 = 9.81;

/// Two links along x, joints about z; gravity is set to −y in the tests.
fn planar_urdf(extra: &str) -> String {
    format!(
        r#"<robot name="planar">
  <link name="base"/>
  <link name="l1"><inertial><origin xyz="{LC1} 0 0"/><mass value="{M1}"/>
    <inertia ixx="0.3" ixy="0" ixz="0" iyy="0.2" iyz="0" izz="{I1}"/></inertial></link>
  <link name="l2"><inertial><origin xyz="{LC2} 0 0"/><mass value="{M2}"/>
    <inertia ixx="0.05" ixy="0" ixz="0" iyy="0.04" iyz="0" izz="{I2}"/></inertial></link>
  <link name="tip"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="50" velocity="2"/></joint>
  <joint name="j2" type="continuous"><parent link="l1"/><child link="l2"/>
    <origin xyz="{L1} 0 0"/><axis xyz="0 0 1"/><limit effort="20" velocity="3"/></joint>
  <joint name="jt" type="fixed"><parent link="l2"/><child link="tip"/><origin xyz="{L2} 0 0"/></joint>
  {extra}
</robot>"#
    )
}

fn planar() -> RobotModel {
    let mut m = RobotModel::from_urdf_str(&planar_urdf(""), "base", "tip").expect("planar model");
    m.set_gravity([0.0, -G0, 0.0]);
    m
}

/// Textbook (Spong) closed form: M, h (Coriolis + gravity), g.
fn planar_truth(q: &[f64], qd: &[f64]) -> (DMatrix<f64>, DVector<f64>, DVector<f64>) {
    let (c2, s2) = (q[1].cos(), q[1].sin());
    let m11 = M1 * LC1 * LC1 + M2 * (L1 * L1 + LC2 * LC2 + 2.0 * L1 * LC2 * c2) + I1 + I2;
    let m12 = M2 * (LC2 * LC2 + L1 * LC2 * c2) + I2;
    let m22 = M2 * LC2 * LC2 + I2;
    let hh = M2 * L1 * LC2 * s2;
    let g1 = (M1 * LC1 + M2 * L1) * G0 * q[0].cos() + M2 * LC2 * G0 * (q[0] + q[1]).cos();
    let g2 = M2 * LC2 * G0 * (q[0] + q[1]).cos();
    let c = [
        -hh * (2.0 * qd[0] * qd[1] + qd[1] * qd[1]),
        hh * qd[0] * qd[0],
    ];
    (
        DMatrix::from_row_slice(2, 2, &[m11, m12, m12, m22]),
        dv(&[c[0] + g1, c[1] + g2]),
        dv(&[g1, g2]),
    )
}

#[test]
fn planar_two_link_matches_closed_form() {
    let m = planar();
    assert_eq!(m.dof(), 2);
    assert_eq!(m.joints()[0].kind, JointKind::Revolute);
    assert_eq!(m.joints()[1].kind, JointKind::Continuous);
    assert_eq!(m.joints()[1].lower, f64::NEG_INFINITY);
    assert_eq!(m.joints()[1].upper, f64::INFINITY);
    assert_eq!(m.joints()[0].effort_limit, 50.0);
    assert_eq!(m.joints()[1].velocity_limit, 3.0);
    let mut d = m.new_data();
    let mut rng = Rng(0x1234_5678);
    for _ in 0..50 {
        let q = rng.vec(2, -3.0, 3.0);
        let qd = rng.vec(2, -2.0, 2.0);
        let tau = rng.vec(2, -10.0, 10.0);
        let (mt, ht, gt) = planar_truth(&q, &qd);
        let mm = m.mass_matrix(&mut d, &q).expect("M").clone();
        assert_mat_close(&mm, &mt, 1e-12, "M");
        let h = m.nonlinear_effects(&mut d, &q, &qd).expect("h").clone();
        assert_mat_close(&h, &ht, 1e-12, "nle");
        let g = m.gravity_torques(&mut d, &q).expect("g").clone();
        assert_mat_close(&g, &gt, 1e-12, "g");
        let qdd_t = mt.clone().lu().solve(&(dv(&tau) - &ht)).expect("solve");
        let qdd = m
            .forward_dynamics(&mut d, &q, &qd, &tau)
            .expect("fd")
            .clone();
        assert_mat_close(&qdd, &qdd_t, 1e-11, "qdd");
        // tip position, closed form
        let pose = m.tip_pose(&mut d, &q).expect("pose");
        let (x, y) = (
            L1 * q[0].cos() + L2 * (q[0] + q[1]).cos(),
            L1 * q[0].sin() + L2 * (q[0] + q[1]).sin(),
        );
        assert_close(pose.translation.vector.x, x, 1e-12, "x");
        assert_close(pose.translation.vector.y, y, 1e-12, "y");
        assert_close(pose.translation.vector.z, 0.0, 1e-12, "z");
        assert_close(
            pose.rotation.angle(),
            (q[0] + q[1]).sin().atan2((q[0] + q[1]).cos()).abs(),
            1e-9,
            "angle",
        );
    }
}

#[test]
fn lumping_fixed_children_and_frozen_branches() {
    // Split link 2's mass: a fixed child below the tip and a frozen revolute
    // branch off link 1 carry point masses; the result must equal a 2-link arm
    // whose inertias are combined by hand.
    let mp = 0.8; // point mass below the tip at x = L2 in l2
    let mb = 0.6; // point mass on a branch off l1 at (0.1, 0.2, 0) via a revolute joint at q=0
    let extra = format!(
        r#"<link name="payload"><inertial><mass value="{mp}"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>
    <joint name="jp" type="fixed"><parent link="tip"/><child link="payload"/></joint>
    <link name="branch"><inertial><mass value="{mb}"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>
    <joint name="jb" type="revolute"><parent link="l1"/><child link="branch"/>
      <origin xyz="0.1 0.2 0" rpy="0 0 0.5"/><axis xyz="1 0 0"/>
      <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>"#
    );
    let mut m = RobotModel::from_urdf_str(&planar_urdf(&extra), "base", "tip").expect("model");
    m.set_gravity([0.0, -G0, 0.0]);
    assert_eq!(m.dof(), 2);
    assert!(m.lumped_links(1).contains(&"payload".to_string()));
    assert!(m.lumped_links(0).contains(&"branch".to_string()));
    assert_close(m.body_mass(0).expect("b0"), M1 + mb, 1e-15, "m0");
    assert_close(m.body_mass(1).expect("b1"), M2 + mp, 1e-15, "m1");
    // Reference: same arm written with combined inertials (parallel axis by hand).
    let m2 = M2 + mp;
    let c2 = (M2 * LC2 + mp * L2) / m2;
    let izz2 = I2 + M2 * (LC2 - c2).powi(2) + mp * (L2 - c2).powi(2);
    let m1 = M1 + mb;
    let (c1x, c1y) = ((M1 * LC1 + mb * 0.1) / m1, (mb * 0.2) / m1);
    let izz1 = I1
        + M1 * ((LC1 - c1x).powi(2) + c1y.powi(2))
        + mb * ((0.1 - c1x).powi(2) + (0.2 - c1y).powi(2));
    let ixx1 = 0.3 + M1 * c1y * c1y + mb * (0.2 - c1y).powi(2);
    let iyy1 = 0.2 + M1 * (LC1 - c1x).powi(2) + mb * (0.1 - c1x).powi(2);
    let ixy1 = -(M1 * (LC1 - c1x) * (-c1y) + mb * (0.1 - c1x) * (0.2 - c1y));
    let iyy2 = 0.04 + M2 * (LC2 - c2).powi(2) + mp * (L2 - c2).powi(2);
    let reference = format!(
        r#"<robot name="r">
  <link name="base"/>
  <link name="l1"><inertial><origin xyz="{c1x} {c1y} 0"/><mass value="{m1}"/>
    <inertia ixx="{ixx1}" ixy="{ixy1}" ixz="0" iyy="{iyy1}" iyz="0" izz="{izz1}"/></inertial></link>
  <link name="l2"><inertial><origin xyz="{c2} 0 0"/><mass value="{m2}"/>
    <inertia ixx="0.05" ixy="0" ixz="0" iyy="{iyy2}" iyz="0" izz="{izz2}"/></inertial></link>
  <link name="tip"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="50" velocity="2"/></joint>
  <joint name="j2" type="continuous"><parent link="l1"/><child link="l2"/>
    <origin xyz="{L1} 0 0"/><axis xyz="0 0 1"/></joint>
  <joint name="jt" type="fixed"><parent link="l2"/><child link="tip"/><origin xyz="{L2} 0 0"/></joint>
</robot>"#
    );
    let mut r = RobotModel::from_urdf_str(&reference, "base", "tip").expect("reference");
    r.set_gravity([0.3, -G0, 1.0]);
    m.set_gravity([0.3, -G0, 1.0]);
    let (mut d, mut dr) = (m.new_data(), r.new_data());
    let mut rng = Rng(99);
    for _ in 0..20 {
        let q = rng.vec(2, -3.0, 3.0);
        let qd = rng.vec(2, -2.0, 2.0);
        let qdd = rng.vec(2, -5.0, 5.0);
        let a = m.rnea(&mut d, &q, &qd, &qdd).expect("rnea").clone();
        let b = r.rnea(&mut dr, &q, &qd, &qdd).expect("rnea").clone();
        assert_mat_close(&a, &b, 1e-12, "lumped rnea");
        let a = m.mass_matrix(&mut d, &q).expect("M").clone();
        let b = r.mass_matrix(&mut dr, &q).expect("M").clone();
        assert_mat_close(&a, &b, 1e-12, "lumped M");
    }
}

// ---------------------------------------------------------------- cart-pole (prismatic)

#[test]
fn prismatic_cart_pole_matches_closed_form() {
    let (mc, mp, l, ip) = (3.0, 0.7, 0.4, 0.02);
    let xml = format!(
        r#"<robot name="cp">
  <link name="world"/>
  <link name="cart"><inertial><mass value="{mc}"/>
    <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial></link>
  <link name="pole"><inertial><origin xyz="{l} 0 0"/><mass value="{mp}"/>
    <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="{ip}"/></inertial></link>
  <joint name="slide" type="prismatic"><parent link="world"/><child link="cart"/>
    <axis xyz="2 0 0"/><limit lower="-1" upper="1.5" effort="100" velocity="1"/></joint>
  <joint name="hinge" type="continuous"><parent link="cart"/><child link="pole"/>
    <axis xyz="0 0 1"/></joint>
</robot>"#
    );
    let mut m = RobotModel::from_urdf_str(&xml, "world", "pole").expect("cart-pole");
    m.set_gravity([0.0, -G0, 0.0]);
    assert_eq!(m.joints()[0].kind, JointKind::Prismatic);
    assert_eq!((m.joints()[0].lower, m.joints()[0].upper), (-1.0, 1.5));
    let mut d = m.new_data();
    let mut rng = Rng(7);
    for _ in 0..30 {
        let q = rng.vec(2, -2.0, 2.0);
        let qd = rng.vec(2, -2.0, 2.0);
        let tau = rng.vec(2, -5.0, 5.0);
        let (s, c) = q[1].sin_cos();
        let mt =
            DMatrix::from_row_slice(2, 2, &[mc + mp, -mp * l * s, -mp * l * s, mp * l * l + ip]);
        let ht = dv(&[-mp * l * c * qd[1] * qd[1], mp * G0 * l * c]);
        let mm = m.mass_matrix(&mut d, &q).expect("M").clone();
        assert_mat_close(&mm, &mt, 1e-12, "cart-pole M");
        let h = m.nonlinear_effects(&mut d, &q, &qd).expect("h").clone();
        assert_mat_close(&h, &ht, 1e-12, "cart-pole h");
        let qdd_t = mt.lu().solve(&(dv(&tau) - ht)).expect("solve");
        let qdd = m
            .forward_dynamics(&mut d, &q, &qd, &tau)
            .expect("fd")
            .clone();
        assert_mat_close(&qdd, &qdd_t, 1e-11, "cart-pole qdd");
        // T = ½(mc + mp) ẋ² − mp l sin θ ẋ θ̇ + ½(mp l² + ip) θ̇²: ∂T/∂x = 0,
        // ∂T/∂θ = −mp l cos θ ẋ θ̇.
        let mt_ = m.momentum_terms(&mut d, &q, &qd).expect("momentum");
        assert_mat_close(mt_.momentum, &(&mm * dv(&qd)), 1e-12, "cart-pole p");
        let ct = dv(&[0.0, -mp * l * c * qd[0] * qd[1]]);
        assert_mat_close(mt_.coriolis_transpose_qd, &ct, 1e-12, "cart-pole Cᵀq̇");
        assert_mat_close(
            mt_.gravity,
            &dv(&[0.0, mp * G0 * l * c]),
            1e-12,
            "cart-pole g",
        );
        let p = m.tip_pose(&mut d, &q).expect("pose").translation.vector;
        assert_close(p.x, q[0], 1e-14, "cart x");
        check_jacobian_fd(&m, &q);
        check_jdot_fd(&m, &q, &qd);
    }
}

// ---------------------------------------------------------------- shipped arm

fn arm() -> RobotModel {
    arm6::load().expect("shipped arm loads")
}

#[test]
fn arm6_loads_with_limits() {
    let m = arm();
    assert_eq!(m.dof(), 6);
    assert_eq!(m.link_names()[5], "wrist_3_link");
    for j in m.joints() {
        assert_eq!(j.kind, JointKind::Revolute);
        assert!(j.lower < j.upper && j.velocity_limit > 0.0 && j.effort_limit > 0.0);
    }
    for (i, q) in arm6::HOME_Q.iter().enumerate() {
        assert!(*q > m.joints()[i].lower && *q < m.joints()[i].upper);
    }
}

#[test]
fn arm6_inverse_and_forward_dynamics_agree() {
    let m = arm();
    let mut d = m.new_data();
    let mut rng = Rng(0xdead_beef);
    for _ in 0..100 {
        let q = rng.vec(6, -3.0, 3.0);
        let qd = rng.vec(6, -2.0, 2.0);
        let qdd = rng.vec(6, -4.0, 4.0);
        let tau = m.rnea(&mut d, &q, &qd, &qdd).expect("rnea").clone();
        let back = m
            .forward_dynamics(&mut d, &q, &qd, tau.as_slice())
            .expect("fd")
            .clone();
        assert_mat_close(&back, &dv(&qdd), 1e-9, "aba(rnea(qdd))");
        // M q̈ + h == τ (CRBA vs RNEA)
        let (mm, h) = m.mass_matrix_and_nle(&mut d, &q, &qd).expect("M,h");
        let (mm, h) = (mm.clone(), h.clone());
        assert_mat_close(&(&mm * dv(&qdd) + &h), &tau, 1e-10, "M qdd + h");
        // M symmetric positive definite
        assert_mat_close(&mm.transpose(), &mm, 1e-15, "M symmetric");
        let eig = mm.clone().symmetric_eigen();
        assert!(eig.eigenvalues.min() > 0.0, "M not PD: {}", eig.eigenvalues);
        // ABA vs Cholesky solve (a second method)
        let tau2 = rng.vec(6, -30.0, 30.0);
        let qdd_c = mm.cholesky().expect("chol").solve(&(dv(&tau2) - &h));
        let qdd_a = m
            .forward_dynamics(&mut d, &q, &qd, &tau2)
            .expect("fd")
            .clone();
        assert_mat_close(&qdd_a, &qdd_c, 1e-9, "aba vs cholesky");
        // g and h are RNEA special cases
        let g = m.gravity_torques(&mut d, &q).expect("g").clone();
        let g2 = m
            .rnea(&mut d, &q, &[0.0; 6], &[0.0; 6])
            .expect("rnea")
            .clone();
        assert_mat_close(&g, &g2, 1e-15, "g");
        let h2 = m.nonlinear_effects(&mut d, &q, &qd).expect("h").clone();
        assert_mat_close(&h2, &h, 1e-15, "h");
    }
}

#[test]
fn arm6_energy_rate_equals_power() {
    // Independent check of M and h: for a free motion without gravity,
    // d/dt (½ q̇ᵀ M q̇) = q̇ᵀ τ, i.e. q̇ᵀ(½ Ṁ q̇ − C q̇) = 0 with Ṁ by finite differences.
    let mut m = arm();
    m.set_gravity([0.0; 3]);
    let mut d = m.new_data();
    let mut rng = Rng(31337);
    for _ in 0..20 {
        let q = rng.vec(6, -3.0, 3.0);
        let qd = rng.vec(6, -2.0, 2.0);
        let h = 1e-6;
        let qp: Vec<f64> = q.iter().zip(&qd).map(|(a, b)| a + h * b).collect();
        let qm: Vec<f64> = q.iter().zip(&qd).map(|(a, b)| a - h * b).collect();
        let mp = m.mass_matrix(&mut d, &qp).expect("M").clone();
        let mmn = m.mass_matrix(&mut d, &qm).expect("M").clone();
        let mdot = (mp - mmn) / (2.0 * h);
        let c = m.nonlinear_effects(&mut d, &q, &qd).expect("h").clone();
        let v = dv(&qd);
        let lhs = 0.5 * v.dot(&(&mdot * &v));
        let rhs = v.dot(&c);
        assert_close(lhs, rhs, 1e-6, "q̇ᵀ(½Ṁq̇) = q̇ᵀ C q̇");
    }
}

#[test]
fn arm6_momentum_terms_match_m_qd_the_kinetic_energy_gradient_and_g() {
    // p = M q̇ (CRBA), g (RNEA at rest) and Cᵀ q̇ = ∂T/∂q with T = ½ q̇ᵀ M q̇
    // by central differences of T along each joint (Lagrange's equations).
    let m = arm();
    let mut d = m.new_data();
    let mut rng = Rng(2718);
    for _ in 0..20 {
        let q = rng.vec(6, -3.0, 3.0);
        let qd = rng.vec(6, -3.0, 3.0);
        let mm = m.mass_matrix(&mut d, &q).expect("M").clone();
        let g = m.gravity_torques(&mut d, &q).expect("g").clone();
        let v = dv(&qd);
        let mut dtdq = DVector::zeros(6);
        let h = 1e-5;
        for i in 0..6 {
            let (mut qp, mut qm) = (q.clone(), q.clone());
            qp[i] += h;
            qm[i] -= h;
            let tp = 0.5 * v.dot(&(m.mass_matrix(&mut d, &qp).expect("M") * &v));
            let tm = 0.5 * v.dot(&(m.mass_matrix(&mut d, &qm).expect("M") * &v));
            dtdq[i] = (tp - tm) / (2.0 * h);
        }
        let t = m.momentum_terms(&mut d, &q, &qd).expect("momentum");
        assert_mat_close(t.momentum, &(&mm * &v), 1e-13, "p = M q̇");
        assert_mat_close(t.gravity, &g, 1e-13, "g");
        assert_mat_close(t.coriolis_transpose_qd, &dtdq, 1e-8, "Cᵀ q̇ = ∂T/∂q");
    }
    // Wrong sizes are refused, not read past.
    assert!(m.momentum_terms(&mut d, &[0.0; 5], &[0.0; 6]).is_err());
    assert!(m.momentum_terms(&mut d, &[0.0; 6], &[0.0; 7]).is_err());
}

#[test]
fn one_data_reuses_kinematics_only_for_its_model_and_the_same_q() {
    // A longer upper arm: same dof, different geometry.
    let a = arm();
    let xml = arm6::URDF.replace(r#"<origin xyz="-0.425 0 0""#, r#"<origin xyz="-0.6 0 0""#);
    assert_ne!(xml, arm6::URDF);
    let b = RobotModel::from_urdf_str(&xml, arm6::BASE_LINK, arm6::TIP_LINK).expect("b");
    let fresh = |m: &RobotModel, q: &[f64]| {
        let mut d = m.new_data();
        let p = m.tip_pose(&mut d, q).expect("pose");
        let mm = m.mass_matrix(&mut d, q).expect("M").clone();
        (p, mm)
    };
    let q1 = arm6::HOME_Q;
    let mut q2 = q1;
    q2[2] += 1e-9;
    let mut shared = a.new_data();
    for (m, q) in [
        (&a, q1),
        (&b, q1),
        (&a, q1),
        (&a, q2),
        (&b, q2),
        (&b, q1),
        (&a.clone(), q1),
    ] {
        let (p, mm) = fresh(m, &q);
        let p_shared = m.tip_pose(&mut shared, &q).expect("pose");
        assert_eq!(p_shared, p, "tip pose from shared data");
        assert_eq!(
            m.mass_matrix(&mut shared, &q).expect("M"),
            &mm,
            "M from shared data"
        );
    }
    assert_ne!(fresh(&a, &q1).0, fresh(&b, &q1).0, "the two models differ");
}

/// Rotation vector of `r`, accurate for small angles (atan2 of the skew part).
fn rot_log(r: &na::Matrix3<f64>) -> na::Vector3<f64> {
    let w = na::Vector3::new(
        r[(2, 1)] - r[(1, 2)],
        r[(0, 2)] - r[(2, 0)],
        r[(1, 0)] - r[(0, 1)],
    ) * 0.5;
    let s = w.norm();
    let c = (r.trace() - 1.0) * 0.5;
    let th = s.atan2(c);
    if s < 1e-300 {
        w
    } else {
        w * (th / s)
    }
}

fn check_jacobian_fd(m: &RobotModel, q: &[f64]) {
    let n = m.dof();
    let mut d = m.new_data();
    let j = m.tip_jacobian(&mut d, q).expect("J").clone();
    let h = 1e-6;
    for i in 0..n {
        let mut qp = q.to_vec();
        let mut qm = q.to_vec();
        qp[i] += h;
        qm[i] -= h;
        let tp = m.tip_pose(&mut d, &qp).expect("pose");
        let tm = m.tip_pose(&mut d, &qm).expect("pose");
        let lin = (tp.translation.vector - tm.translation.vector) / (2.0 * h);
        let dr = tp.rotation.to_rotation_matrix().into_inner()
            * tm.rotation.to_rotation_matrix().into_inner().transpose();
        let ang = rot_log(&dr) / (2.0 * h);
        for k in 0..3 {
            assert_close(j[(k, i)], lin[k], 1e-7, "J linear vs FD");
            assert_close(j[(k + 3, i)], ang[k], 1e-7, "J angular vs FD");
        }
    }
}

fn check_jdot_fd(m: &RobotModel, q: &[f64], qd: &[f64]) {
    let mut d = m.new_data();
    let a = m.tip_jdot_qdot(&mut d, q, qd).expect("jdot");
    let h = 1e-6;
    let qp: Vec<f64> = q.iter().zip(qd).map(|(a, b)| a + h * b).collect();
    let qm: Vec<f64> = q.iter().zip(qd).map(|(a, b)| a - h * b).collect();
    let v = dv(qd);
    let jp = m.tip_jacobian(&mut d, &qp).expect("J").clone() * &v;
    let jm = m.tip_jacobian(&mut d, &qm).expect("J").clone() * &v;
    let fd = (jp - jm) / (2.0 * h);
    for k in 0..6 {
        assert_close(a[k], fd[k], 1e-6, "Jdot qdot vs FD");
    }
}

#[test]
fn arm6_jacobian_and_jdot_match_finite_differences() {
    let m = arm();
    let mut rng = Rng(2024);
    for _ in 0..30 {
        let q = rng.vec(6, -3.0, 3.0);
        let qd = rng.vec(6, -2.0, 2.0);
        check_jacobian_fd(&m, &q);
        check_jdot_fd(&m, &q, &qd);
    }
    let p = planar();
    check_jacobian_fd(&p, &[0.3, -1.1]);
    check_jdot_fd(&p, &[0.3, -1.1], &[0.7, 1.9]);
}

#[test]
fn arm6_kinematics_match_k_crate() {
    let m = arm();
    let mut d = m.new_data();
    let chain = k::Chain::<f64>::from(&urdf_rs::read_from_string(arm6::URDF).expect("urdf"));
    let end = chain.find_link("tool0").expect("tool0 node");
    let serial = k::SerialChain::from_end(end);
    let mut rng = Rng(5);
    for _ in 0..20 {
        let q = rng.vec(6, -3.0, 3.0);
        serial.set_joint_positions(&q).expect("k set q");
        serial.update_transforms();
        let tk = serial.end_transform();
        let jk = k::jacobian(&serial);
        let t = m.tip_pose(&mut d, &q).expect("pose");
        assert!((t.translation.vector - tk.translation.vector).amax() < 1e-12);
        assert!(t.rotation.angle_to(&tk.rotation) < 1e-9);
        let j = m.tip_jacobian(&mut d, &q).expect("J");
        for r in 0..6 {
            for c in 0..6 {
                assert_close(j[(r, c)], jk[(r, c)], 1e-12, "J vs k");
            }
        }
    }
}

/// Straight line from the home tip position to home + (0.2, −0.2, 0.05) m
/// with the orientation held: solve IK along it (Newton on the 6-D pose
/// error) and check joint limits and the smallest singular value of J.
#[test]
fn arm6_home_motion_far_from_singularities_and_limits() {
    let m = arm();
    let mut d = m.new_data();
    let mut q = arm6::HOME_Q.to_vec();
    let home = m.tip_pose(&mut d, &q).expect("pose");
    let p0 = home.translation.vector;
    let r0 = home.rotation.to_rotation_matrix().into_inner();
    let off = na::Vector3::new(0.2, -0.2, 0.05);
    let mut min_sv = f64::INFINITY;
    let steps = 200;
    for s in 0..=steps {
        let target = p0 + off * (s as f64 / steps as f64);
        for _ in 0..50 {
            let t = m.tip_pose(&mut d, &q).expect("pose");
            let ep = target - t.translation.vector;
            let er = rot_log(&(r0 * t.rotation.to_rotation_matrix().into_inner().transpose()));
            let e = na::Vector6::new(ep.x, ep.y, ep.z, er.x, er.y, er.z);
            if e.norm() < 1e-12 {
                break;
            }
            let j =
                na::Matrix6::from_iterator(m.tip_jacobian(&mut d, &q).expect("J").iter().cloned());
            let dq = j.lu().solve(&e).expect("J invertible");
            for i in 0..6 {
                q[i] += dq[i];
            }
        }
        let t = m.tip_pose(&mut d, &q).expect("pose");
        assert!(
            (t.translation.vector - target).norm() < 1e-9,
            "IK converged at step {s}"
        );
        let j = m.tip_jacobian(&mut d, &q).expect("J").clone();
        let sv = j.svd(false, false).singular_values.min();
        min_sv = min_sv.min(sv);
        for (i, ji) in m.joints().iter().enumerate() {
            let margin = 0.3;
            assert!(
                q[i] > ji.lower + margin && q[i] < ji.upper - margin,
                "joint {i} near limit: {}",
                q[i]
            );
        }
    }
    eprintln!("arm6 home motion: min singular value of J = {min_sv:.4}, final q = {q:?}");
    assert!(min_sv > 0.05, "min singular value {min_sv}");
}

// ---------------------------------------------------------------- errors

#[test]
fn errors_are_typed() {
    let xml = planar_urdf("");
    assert!(matches!(
        RobotModel::from_urdf_str(&xml, "nope", "tip"),
        Err(RobotError::UnknownLink { role: "base", .. })
    ));
    assert!(matches!(
        RobotModel::from_urdf_str(&xml, "base", "nope"),
        Err(RobotError::UnknownLink { role: "tip", .. })
    ));
    // tip above base
    assert!(matches!(
        RobotModel::from_urdf_str(&xml, "l2", "l1"),
        Err(RobotError::NotAChain { .. })
    ));
    // only a fixed joint between
    assert!(matches!(
        RobotModel::from_urdf_str(&xml, "l2", "tip"),
        Err(RobotError::NoMovableJoint { .. })
    ));
    // sibling branch: side is not below l2
    let side = r#"<link name="side"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
      <joint name="js" type="revolute"><parent link="l1"/><child link="side"/><axis xyz="0 0 1"/>
      <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>"#;
    assert!(matches!(
        RobotModel::from_urdf_str(&planar_urdf(side), "l2", "side"),
        Err(RobotError::NotAChain { .. })
    ));
    // floating joint on the chain
    let fl = r#"<link name="free"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
      <joint name="jf" type="floating"><parent link="tip"/><child link="free"/></joint>"#;
    match RobotModel::from_urdf_str(&planar_urdf(fl), "base", "free") {
        Err(RobotError::UnsupportedJoint { joint, kind }) => {
            assert_eq!(joint, "jf");
            assert_eq!(kind, "floating");
        }
        other => panic!("expected UnsupportedJoint, got {other:?}"),
    }
    // moving link without inertia
    let massless = r#"<link name="ghost"/>
      <joint name="jg" type="revolute"><parent link="tip"/><child link="ghost"/><axis xyz="0 0 1"/>
      <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>"#;
    match RobotModel::from_urdf_str(&planar_urdf(massless), "base", "ghost") {
        Err(RobotError::MissingInertia { link, mass }) => {
            assert_eq!(link, "ghost");
            assert_eq!(mass, 0.0);
        }
        other => panic!("expected MissingInertia, got {other:?}"),
    }
    // zero axis
    let bad_axis = planar_urdf("").replace(
        r#"<axis xyz="0 0 1"/><limit lower"#,
        r#"<axis xyz="0 0 0"/><limit lower"#,
    );
    assert!(matches!(
        RobotModel::from_urdf_str(&bad_axis, "base", "tip"),
        Err(RobotError::InvalidUrdf { .. })
    ));
    // unparsable XML, unreadable file
    assert!(matches!(
        RobotModel::from_urdf_str("<robot", "base", "tip"),
        Err(RobotError::Urdf { path: None, .. })
    ));
    assert!(matches!(
        RobotModel::from_urdf_file("/nonexistent/x.urdf", "base", "tip"),
        Err(RobotError::Urdf { path: Some(_), .. })
    ));

    let m = planar();
    let mut d = m.new_data();
    match m.rnea(&mut d, &[0.0; 3], &[0.0; 2], &[0.0; 2]) {
        Err(RobotError::SizeMismatch {
            what,
            input,
            required,
        }) => {
            assert_eq!((what, input, required), ("q", 3, 2));
        }
        other => panic!("expected SizeMismatch, got {other:?}"),
    }
    assert!(matches!(
        m.forward_dynamics(&mut d, &[0.0; 2], &[0.0; 2], &[1.0]),
        Err(RobotError::SizeMismatch {
            what: "tau",
            input: 1,
            required: 2
        })
    ));
    match m.nonlinear_effects(&mut d, &[0.0, 1.0], &[f64::NAN, 0.0]) {
        Err(RobotError::NonFinite { what, index }) => assert_eq!((what, index), ("qd", 0)),
        other => panic!("expected NonFinite, got {other:?}"),
    }
    assert!(matches!(
        m.tip_pose(&mut d, &[0.0, f64::INFINITY]),
        Err(RobotError::NonFinite {
            what: "q",
            index: 1
        })
    ));
    // data of another model
    let mut d6 = arm().new_data();
    assert!(matches!(
        m.mass_matrix(&mut d6, &[0.0; 2]),
        Err(RobotError::SizeMismatch { .. })
    ));
    // messages name the field
    let msg = RobotError::SizeMismatch {
        what: "q",
        input: 3,
        required: 2,
    }
    .to_string();
    assert!(msg.contains('q') && msg.contains('3') && msg.contains('2'));
}

#[test]
fn arm6_home_pose_and_inertias_are_valid() {
    let m = arm();
    let mut d = m.new_data();
    let t = m.tip_pose(&mut d, &arm6::HOME_Q).expect("pose");
    let p = t.translation.vector;
    // documented in urdf/README.md
    assert!(
        (p - na::Vector3::new(-0.4956, -0.1333, 0.2603)).amax() < 1e-4,
        "{p}"
    );
    // tool z axis points down
    let z = t.rotation * na::Vector3::z();
    assert!((z + na::Vector3::z()).norm() < 1e-9, "{z}");
    // every URDF inertia is physically valid: PD, triangle inequality
    let robot = urdf_rs::read_from_string(arm6::URDF).expect("urdf");
    let mut n_inertial = 0;
    for l in &robot.links {
        let i = &l.inertial.inertia;
        if l.inertial.mass.value == 0.0 {
            continue;
        }
        n_inertial += 1;
        let mat = na::Matrix3::new(
            i.ixx, i.ixy, i.ixz, i.ixy, i.iyy, i.iyz, i.ixz, i.iyz, i.izz,
        );
        let e = mat.symmetric_eigen().eigenvalues;
        assert!(e.min() > 0.0, "{}: not PD", l.name);
        for k in 0..3 {
            assert!(
                e[k] <= e[(k + 1) % 3] + e[(k + 2) % 3] + 1e-15,
                "{}: triangle",
                l.name
            );
        }
    }
    assert_eq!(n_inertial, 7);
}

/// The embedded URDF is the repository's `urdf/dtp_arm6.urdf` (a stale copy
/// cannot exist: `include_str!` reads the file at build time; this guards the
/// path).
#[test]
fn embedded_urdf_is_the_shipped_file() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../urdf/dtp_arm6.urdf");
    assert_eq!(
        std::fs::read_to_string(path).expect("urdf file"),
        arm6::URDF
    );
}

// ------------------------------------------------- payload and scaled bodies

/// The shipped URDF, parsed, for editing inertials.
fn arm6_robot() -> urdf_rs::Robot {
    urdf_rs::read_from_string(arm6::URDF).expect("urdf")
}

fn from_robot(robot: &urdf_rs::Robot) -> RobotModel {
    let xml = urdf_rs::write_to_string(robot).expect("write");
    RobotModel::from_urdf_str(&xml, arm6::BASE_LINK, arm6::TIP_LINK).expect("model")
}

/// M, g and h of two models agree at random states.
fn assert_same_dynamics(a: &RobotModel, b: &RobotModel, tol: f64, what: &str) {
    let (mut da, mut db) = (a.new_data(), b.new_data());
    let mut rng = Rng(0x5ca1_ab1e);
    for _ in 0..20 {
        let q = rng.vec(6, -3.0, 3.0);
        let qd = rng.vec(6, -2.0, 2.0);
        let tau = rng.vec(6, -20.0, 20.0);
        let (ma, ha) = a.mass_matrix_and_nle(&mut da, &q, &qd).expect("a");
        let (ma, ha) = (ma.clone(), ha.clone());
        let (mb, hb) = b.mass_matrix_and_nle(&mut db, &q, &qd).expect("b");
        assert_mat_close(&ma, mb, tol, &format!("{what}: M"));
        assert_mat_close(&ha, hb, tol, &format!("{what}: h"));
        let qa = a
            .forward_dynamics(&mut da, &q, &qd, &tau)
            .expect("a")
            .clone();
        let qb = b.forward_dynamics(&mut db, &q, &qd, &tau).expect("b");
        assert_mat_close(&qa, qb, tol, &format!("{what}: qdd"));
    }
}

#[test]
fn tip_payload_equals_a_urdf_with_the_payload_on_the_tip_link() {
    let payload = Inertial {
        mass: 1.3,
        com: [0.02, -0.01, 0.06],
        inertia: [0.004, 0.0002, -0.0003, 0.005, 0.0001, 0.003],
    };
    let mut robot = arm6_robot();
    let tool = robot
        .links
        .iter_mut()
        .find(|l| l.name == arm6::TIP_LINK)
        .expect("tool0");
    tool.inertial.mass.value = payload.mass;
    tool.inertial.origin.xyz = urdf_rs::Vec3(payload.com);
    let [ixx, ixy, ixz, iyy, iyz, izz] = payload.inertia;
    tool.inertial.inertia = urdf_rs::Inertia {
        ixx,
        ixy,
        ixz,
        iyy,
        iyz,
        izz,
    };
    let truth = from_robot(&robot);
    let with = arm().with_tip_payload(&payload).expect("payload");
    assert_same_dynamics(&with, &truth, 1e-12, "payload");
    assert_close(
        with.body_mass(5).expect("m"),
        0.365 + payload.mass,
        1e-15,
        "lumped mass",
    );
    // Zero payload: an exact copy.
    let same = arm().with_tip_payload(&Inertial::default()).expect("zero");
    assert_same_dynamics(&same, &arm(), 0.0, "zero payload");
}

#[test]
fn scaled_body_equals_a_urdf_with_scaled_inertials() {
    // Every body of the shipped arm is one URDF link, so scaling body i is
    // scaling link i's <mass> and <inertia> (centre of mass unchanged).
    let scales = [
        (1.1, 1.1),
        (0.9, 1.2),
        (1.0, 1.0),
        (1.25, 0.8),
        (0.7, 0.7),
        (1.5, 2.0),
    ];
    let mut robot = arm6_robot();
    let mut model = arm();
    let names: Vec<String> = model.link_names().to_vec();
    for (i, (sm, si)) in scales.iter().enumerate() {
        let l = robot
            .links
            .iter_mut()
            .find(|l| l.name == names[i])
            .expect("link");
        l.inertial.mass.value *= sm;
        let it = &mut l.inertial.inertia;
        for v in [
            &mut it.ixx,
            &mut it.ixy,
            &mut it.ixz,
            &mut it.iyy,
            &mut it.iyz,
            &mut it.izz,
        ] {
            *v *= si;
        }
        model = model.with_scaled_body(i, *sm, *si).expect("scale");
    }
    assert_same_dynamics(&model, &from_robot(&robot), 1e-12, "scaled");
    // The lumped inertial reads back as the URDF's (forearm: body 2).
    let b = arm().body_inertial(2).expect("body");
    assert_close(b.mass, 2.846, 1e-15, "mass");
    for (k, want) in [-0.2422, 0.0, 0.0265].iter().enumerate() {
        assert_close(b.com[k], *want, 1e-14, "com");
    }
    for (k, want) in [0.0022768, 0.0, 0.0, 0.0375823787, 0.0, 0.0375823787]
        .iter()
        .enumerate()
    {
        assert_close(b.inertia[k], *want, 1e-14, "inertia");
    }
}

#[test]
fn bad_payloads_and_scales_are_refused_naming_the_field() {
    let field_of = |r: Result<RobotModel, RobotError>| match r {
        Err(RobotError::InvalidInertial { field, .. }) => field,
        other => panic!("unexpected {other:?}"),
    };
    let m = arm();
    let p = |mass: f64, com: [f64; 3], inertia: [f64; 6]| Inertial { mass, com, inertia };
    let ok_i = [0.01, 0.0, 0.0, 0.01, 0.0, 0.01];
    let cases = [
        (p(-1.0, [0.0; 3], ok_i), "mass"),
        (p(f64::NAN, [0.0; 3], ok_i), "mass"),
        (p(1.0, [0.0, f64::INFINITY, 0.0], ok_i), "com[1]"),
        (
            p(1.0, [0.0; 3], [0.01, 0.0, 0.0, 0.01, f64::NAN, 0.01]),
            "inertia[4]",
        ),
        // eigenvalues 0.02 and 0 from the off-diagonal: fine; −0.01: not PSD
        (
            p(1.0, [0.0; 3], [-0.01, 0.0, 0.0, 0.01, 0.0, 0.01]),
            "inertia",
        ),
        // principal moments 1, 1, 3: 3 > 1 + 1
        (p(1.0, [0.0; 3], [1.0, 0.0, 0.0, 1.0, 0.0, 3.0]), "inertia"),
    ];
    for (payload, want) in cases {
        assert_eq!(field_of(m.with_tip_payload(&payload)), want, "{payload:?}");
    }
    // A point mass (zero inertia) is physical.
    m.with_tip_payload(&p(0.5, [0.0, 0.0, 0.1], [0.0; 6]))
        .expect("point mass");
    assert_eq!(field_of(m.with_scaled_body(0, 0.0, 1.0)), "mass_scale");
    assert_eq!(
        field_of(m.with_scaled_body(0, 1.0, f64::NAN)),
        "inertia_scale"
    );
    assert!(matches!(
        m.with_scaled_body(6, 1.0, 1.0),
        Err(RobotError::SizeMismatch { .. })
    ));
}

/// The reach ball holds every tip position (20 000 random joint positions
/// within the limits) and is not much larger than what the arm reaches.
#[test]
fn arm6_never_leaves_its_reach_ball() {
    use std::f64::consts::PI;
    let m = arm();
    let r = m.reach();
    let mut d = m.new_data();
    let mut rng = Rng(7);
    let mut farthest = 0.0f64;
    for _ in 0..20_000 {
        let q: Vec<f64> = m
            .joints()
            .iter()
            .map(|j| rng.uniform(j.lower.max(-PI), j.upper.min(PI)))
            .collect();
        let p = m.tip_pose(&mut d, &q).expect("pose").translation.vector;
        let dist = r.distance(&[p.x, p.y, p.z]);
        assert!(
            dist <= r.radius + 1e-12,
            "{dist} m > {} m at {q:?}",
            r.radius
        );
        farthest = farthest.max(dist);
    }
    // UR5e-like: upper arm 0.425 m, forearm 0.392 m, wrist offsets; the
    // sum counts the offsets at right angles as if in line (1.150 m; the
    // samples reach 0.968 m).
    assert!(r.radius > 0.9 && r.radius < 1.3, "{r:?}");
    assert!(farthest > 0.8 * r.radius, "{farthest} m of {r:?}");
    // The centre is the first joint's origin: a turn of joint 1 moves the
    // tip on a circle about its axis, at a fixed distance from the centre.
    let mut q = arm6::HOME_Q.to_vec();
    let at = |q: &[f64], d: &mut RobotData| {
        let p = m.tip_pose(d, q).expect("pose").translation.vector;
        r.distance(&[p.x, p.y, p.z])
    };
    let d0 = at(&q, &mut d);
    q[0] += 1.0;
    assert_close(at(&q, &mut d), d0, 1e-12, "joint 1 keeps the distance");
}
