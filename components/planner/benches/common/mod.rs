//! Horizon problems shared by the planner benchmarks.

use dtp_planner::HorizonProblem;

/// (name, problem): a long horizon from rest and a short one at the end of a
/// motion (no bound active: the fast path), and a velocity-limited one
/// (0.2 m in 1.3 s at 0.2 m/s: Clarabel on the X and Y axes).
pub fn problems() -> [(&'static str, HorizonProblem); 3] {
    let target = [0.2, -0.2, 0.05];
    let mut x0 = [0.0; 9];
    x0[0] = 0.195;
    x0[1] = 0.02;
    x0[3] = -0.196;
    x0[4] = -0.015;
    x0[6] = 0.049;
    [
        (
            "10 s, from rest",
            HorizonProblem {
                x0: [0.0; 9],
                t0: 0.03,
                t_n: 10.0,
                target,
            },
        ),
        (
            "0.3 s, end of a motion",
            HorizonProblem {
                x0,
                t0: 9.7,
                t_n: 10.0,
                target,
            },
        ),
        (
            "1.3 s, velocity-limited",
            HorizonProblem {
                x0: [0.0; 9],
                t0: 0.0,
                t_n: 1.3,
                target,
            },
        ),
    ]
}
