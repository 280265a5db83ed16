//! URDF -> serial chain: path search, fixed-joint folding and inertia lumping.

use crate::na::{Matrix3, Rotation3, Vector3};
use crate::{Body, JointInfo, JointKind, RobotError, RobotModel};
use std::collections::HashMap;

/// Rigid transform as (rotation, translation): `x_parent = r * x_child + p`.
#[derive(Clone, Copy)]
struct Tf {
    r: Matrix3<f64>,
    p: Vector3<f64>,
}

impl Tf {
    fn identity() -> Self {
        Tf {
            r: Matrix3::identity(),
            p: Vector3::zeros(),
        }
    }
    fn compose(&self, o: &Tf) -> Tf {
        Tf {
            r: self.r * o.r,
            p: self.r * o.p + self.p,
        }
    }
}

fn finite3(v: &[f64; 3]) -> bool {
    v.iter().all(|x| x.is_finite())
}

fn pose_tf(pose: &urdf_rs::Pose, what: &str) -> Result<Tf, RobotError> {
    if !finite3(&pose.xyz.0) || !finite3(&pose.rpy.0) {
        return Err(RobotError::InvalidUrdf {
            reason: format!("{what}: non-finite origin"),
        });
    }
    let [roll, pitch, yaw] = pose.rpy.0;
    // URDF rpy: R = Rz(yaw) Ry(pitch) Rx(roll), which is nalgebra's convention.
    let r = Rotation3::from_euler_angles(roll, pitch, yaw).into_inner();
    Ok(Tf {
        r,
        p: Vector3::from(pose.xyz.0),
    })
}

pub(crate) fn hat(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Accumulated inertia of one body about its frame origin: mass, first moment
/// `h = m c` and rotational inertia about the origin.
#[derive(Clone, Copy)]
struct Acc {
    m: f64,
    h: Vector3<f64>,
    i_o: Matrix3<f64>,
}

fn add_inertial(acc: &mut Acc, link: &urdf_rs::Link, t_owner_link: &Tf) -> Result<(), RobotError> {
    let inr = &link.inertial;
    let m = inr.mass.value;
    let i = &inr.inertia;
    let vals = [m, i.ixx, i.ixy, i.ixz, i.iyy, i.iyz, i.izz];
    if vals.iter().any(|x| !x.is_finite()) {
        return Err(RobotError::InvalidUrdf {
            reason: format!("link '{}': non-finite inertial", link.name),
        });
    }
    if m < 0.0 {
        return Err(RobotError::InvalidUrdf {
            reason: format!("link '{}': negative mass {m}", link.name),
        });
    }
    if m == 0.0 && vals[1..].iter().all(|x| *x == 0.0) {
        return Ok(());
    }
    let t = t_owner_link.compose(&pose_tf(
        &inr.origin,
        &format!("link '{}' inertial", link.name),
    )?);
    let ic = Matrix3::new(
        i.ixx, i.ixy, i.ixz, i.ixy, i.iyy, i.iyz, i.ixz, i.iyz, i.izz,
    );
    let ic = t.r * ic * t.r.transpose();
    let c = t.p;
    let hc = hat(&c);
    acc.m += m;
    acc.h += m * c;
    acc.i_o += ic - m * hc * hc;
    Ok(())
}

pub(crate) fn build(
    robot: &urdf_rs::Robot,
    base: &str,
    tip: &str,
) -> Result<RobotModel, RobotError> {
    let mut link_idx: HashMap<&str, usize> = HashMap::new();
    for (i, l) in robot.links.iter().enumerate() {
        if link_idx.insert(l.name.as_str(), i).is_some() {
            return Err(RobotError::InvalidUrdf {
                reason: format!("duplicate link '{}'", l.name),
            });
        }
    }
    let nl = robot.links.len();
    let mut parent_joint: Vec<Option<usize>> = vec![None; nl];
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); nl];
    let mut jlinks = Vec::with_capacity(robot.joints.len());
    for (j, jt) in robot.joints.iter().enumerate() {
        let find = |name: &str| {
            link_idx
                .get(name)
                .copied()
                .ok_or_else(|| RobotError::InvalidUrdf {
                    reason: format!("joint '{}' refers to unknown link '{name}'", jt.name),
                })
        };
        let p = find(&jt.parent.link)?;
        let c = find(&jt.child.link)?;
        if parent_joint[c].is_some() {
            return Err(RobotError::InvalidUrdf {
                reason: format!("link '{}' has more than one parent joint", jt.child.link),
            });
        }
        parent_joint[c] = Some(j);
        children[p].push(j);
        jlinks.push((p, c));
    }
    let base_i = *link_idx.get(base).ok_or_else(|| RobotError::UnknownLink {
        role: "base",
        name: base.to_string(),
    })?;
    let tip_i = *link_idx.get(tip).ok_or_else(|| RobotError::UnknownLink {
        role: "tip",
        name: tip.to_string(),
    })?;

    // Path tip -> base through parent joints.
    let mut path = Vec::new();
    let mut cur = tip_i;
    while cur != base_i {
        match parent_joint[cur] {
            Some(j) if path.len() <= robot.joints.len() => {
                path.push(j);
                cur = jlinks[j].0;
            }
            _ => {
                return Err(RobotError::NotAChain {
                    base: base.to_string(),
                    tip: tip.to_string(),
                })
            }
        }
    }
    path.reverse();

    let mut on_path: Vec<Option<usize>> = vec![None; robot.joints.len()];
    let mut bodies: Vec<Body> = Vec::new();
    let mut joints: Vec<JointInfo> = Vec::new();
    let mut link_names: Vec<String> = Vec::new();
    let mut acc = Tf::identity();
    for &j in &path {
        let jt = &robot.joints[j];
        let origin = pose_tf(&jt.origin, &format!("joint '{}'", jt.name))?;
        let kind = match jt.joint_type {
            urdf_rs::JointType::Fixed => {
                acc = acc.compose(&origin);
                continue;
            }
            urdf_rs::JointType::Revolute => JointKind::Revolute,
            urdf_rs::JointType::Continuous => JointKind::Continuous,
            urdf_rs::JointType::Prismatic => JointKind::Prismatic,
            ref other => {
                return Err(RobotError::UnsupportedJoint {
                    joint: jt.name.clone(),
                    kind: format!("{other:?}").to_lowercase(),
                })
            }
        };
        let axis = Vector3::from(jt.axis.xyz.0);
        let an = axis.norm();
        if !an.is_finite() || an < 1e-12 {
            return Err(RobotError::InvalidUrdf {
                reason: format!("joint '{}': invalid axis", jt.name),
            });
        }
        let lim = &jt.limit;
        let (lower, upper) = match kind {
            JointKind::Continuous => (f64::NEG_INFINITY, f64::INFINITY),
            _ => (lim.lower, lim.upper),
        };
        if lower.is_nan() || upper.is_nan() || lower > upper {
            return Err(RobotError::InvalidUrdf {
                reason: format!("joint '{}': invalid position limits", jt.name),
            });
        }
        let tree = acc.compose(&origin);
        acc = Tf::identity();
        on_path[j] = Some(bodies.len());
        let axis = axis / an;
        let k = hat(&axis);
        bodies.push(Body {
            rot_tree: tree.r,
            pos_tree: tree.p,
            rk: tree.r * k,
            rkk: tree.r * k * k,
            axis,
            prismatic: kind == JointKind::Prismatic,
            mass: 0.0,
            h: Vector3::zeros(),
            i_o: Matrix3::zeros(),
        });
        joints.push(JointInfo {
            name: jt.name.clone(),
            kind,
            lower,
            upper,
            velocity_limit: lim.velocity,
            effort_limit: lim.effort,
        });
        link_names.push(jt.child.link.clone());
    }
    if bodies.is_empty() {
        return Err(RobotError::NoMovableJoint {
            base: base.to_string(),
            tip: tip.to_string(),
        });
    }

    // Lump inertias: depth-first from the base; every joint off the path is
    // frozen at zero, so a link belongs to the last movable path joint above it.
    let nb = bodies.len();
    let mut accs = vec![
        Acc {
            m: 0.0,
            h: Vector3::zeros(),
            i_o: Matrix3::zeros(),
        };
        nb
    ];
    let mut lumped: Vec<Vec<String>> = vec![Vec::new(); nb];
    let mut stack: Vec<(usize, Option<usize>, Tf)> = vec![(base_i, None, Tf::identity())];
    let mut visited = 0usize;
    while let Some((l, owner, t)) = stack.pop() {
        visited += 1;
        if visited > nl {
            return Err(RobotError::InvalidUrdf {
                reason: "kinematic loop".to_string(),
            });
        }
        if let Some(b) = owner {
            add_inertial(&mut accs[b], &robot.links[l], &t)?;
            lumped[b].push(robot.links[l].name.clone());
        }
        for &j in &children[l] {
            let c = jlinks[j].1;
            match on_path[j] {
                Some(b) => stack.push((c, Some(b), Tf::identity())),
                None => {
                    let o = pose_tf(
                        &robot.joints[j].origin,
                        &format!("joint '{}'", robot.joints[j].name),
                    )?;
                    stack.push((c, owner, t.compose(&o)));
                }
            }
        }
    }
    for (b, a) in accs.iter().enumerate() {
        if a.m <= 0.0 {
            return Err(RobotError::MissingInertia {
                link: link_names[b].clone(),
                mass: a.m,
            });
        }
        bodies[b].mass = a.m;
        bodies[b].h = a.h;
        bodies[b].i_o = a.i_o;
    }
    Ok(RobotModel {
        joints,
        bodies,
        link_names,
        lumped,
        base: base.to_string(),
        tip: tip.to_string(),
        tip_rot: acc.r,
        tip_pos: acc.p,
        gravity: [0.0, 0.0, -9.81],
        kinematics_id: crate::next_kinematics_id(),
    })
}
