//! PNG plots of a run: reference vs actual per axis with every predictive
//! horizon as a thin line (as the paper's Figs. 5 and 8), and measured vs
//! estimated MPC computation time (Fig. 7).
//!
//! Text needs a TrueType font; the first of a few common system fonts found is
//! used. Without one the plots are drawn without text.

use std::path::Path;
use std::sync::OnceLock;

use plotters::prelude::*;

use crate::report::{Trace, TraceRow};

const FONT_PATHS: [&str; 4] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
];

fn have_font() -> bool {
    static FONT: OnceLock<bool> = OnceLock::new();
    *FONT.get_or_init(|| {
        for p in FONT_PATHS {
            if let Ok(bytes) = std::fs::read(p) {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return true;
                }
            }
        }
        false
    })
}

type DrawResult = Result<(), Box<dyn std::error::Error>>;

/// Writes `trajectory.png` and `computation_time.png` into `dir`.
pub fn write_plots(dir: &Path, tr: &Trace) -> DrawResult {
    trajectory(&dir.join("trajectory.png"), tr)?;
    computation_time(&dir.join("computation_time.png"), tr)?;
    Ok(())
}

fn trajectory(path: &Path, tr: &Trace) -> DrawResult {
    let text = have_font();
    // A fourth panel when the orientation is planned (the target differs
    // from the start): the angle of reference and actual to the target.
    let angle_to_target = |q: &[f64; 4]| {
        dtp_interfaces::rotation::angle_between(
            &dtp_interfaces::rotation::normalize(q),
            &dtp_interfaces::rotation::normalize(&tr.target_orientation),
        )
    };
    let rotates = tr
        .rows
        .first()
        .is_some_and(|r| angle_to_target(&r.q) > 1e-6);
    let height = if rotates { 1300 } else { 1000 };
    let root = BitMapBackend::new(path, (1200, height)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = if text {
        root.titled(
            &format!(
                "{} — {} scheme, {:?} plant",
                tr.scenario,
                serde_name(&tr.scheme),
                tr.plant
            ),
            ("sans-serif", 22),
        )?
    } else {
        root
    };
    let panels = root.split_evenly((if rotates { 4 } else { 3 }, 1));
    let t_end = tr.rows.last().map_or(1.0, |r| r.t).max(1e-3);
    if rotates {
        let hi = tr
            .rows
            .iter()
            .flat_map(|r| [angle_to_target(&r.ref_q), angle_to_target(&r.q)])
            .fold(1e-3, f64::max)
            * 1.08;
        let mut b = ChartBuilder::on(&panels[3]);
        b.margin(10);
        if text {
            b.x_label_area_size(30).y_label_area_size(70);
        }
        let mut chart = b.build_cartesian_2d(0.0..t_end, 0.0..hi)?;
        if text {
            chart
                .configure_mesh()
                .x_desc("t [s]")
                .y_desc("angle to target orientation [rad]")
                .light_line_style(WHITE.mix(0.0))
                .draw()?;
        } else {
            chart.configure_mesh().x_labels(0).y_labels(0).draw()?;
        }
        for &(a, b) in &tr.holds {
            chart.draw_series(std::iter::once(Rectangle::new(
                [(a, 0.0), (b.min(t_end), hi)],
                RGBColor(255, 200, 120).mix(0.25).filled(),
            )))?;
        }
        chart.draw_series(LineSeries::new(
            tr.rows.iter().map(|r| (r.t, angle_to_target(&r.ref_q))),
            BLUE.stroke_width(2),
        ))?;
        chart.draw_series(LineSeries::new(
            tr.rows.iter().map(|r| (r.t, angle_to_target(&r.q))),
            RED.stroke_width(2),
        ))?;
    }
    for (ax, area) in panels.iter().take(3).enumerate() {
        let vals = tr
            .rows
            .iter()
            .flat_map(|r| [r.ref_p[ax], r.p[ax]])
            .chain([tr.start[ax], tr.target[ax]]);
        let (mut lo, mut hi) = vals.fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| {
            (l.min(v), h.max(v))
        });
        let pad = ((hi - lo) * 0.08).max(1e-3);
        lo -= pad;
        hi += pad;
        let mut b = ChartBuilder::on(area);
        b.margin(10);
        if text {
            b.x_label_area_size(30).y_label_area_size(70);
        }
        let mut chart = b.build_cartesian_2d(0.0..t_end, lo..hi)?;
        let name = ["X", "Y", "Z"][ax];
        if text {
            chart
                .configure_mesh()
                .x_desc("t [s]")
                .y_desc(format!("{name} [m]"))
                .light_line_style(WHITE.mix(0.0))
                .draw()?;
        } else {
            chart
                .configure_mesh()
                .disable_x_mesh()
                .disable_y_mesh()
                .x_labels(0)
                .y_labels(0)
                .draw()?;
        }
        for &(a, b) in &tr.holds {
            chart.draw_series(std::iter::once(Rectangle::new(
                [(a, lo), (b.min(t_end), hi)],
                RGBColor(255, 200, 120).mix(0.25).filled(),
            )))?;
        }
        for h in &tr.horizons {
            let pts: Vec<(f64, f64)> = h
                .horizon
                .t
                .iter()
                .zip(&h.horizon.x)
                .filter(|(t, _)| **t <= t_end)
                .map(|(t, x)| (*t, x[3 * ax]))
                .collect();
            chart.draw_series(LineSeries::new(pts, RGBColor(120, 120, 120).mix(0.5)))?;
        }
        let r = chart.draw_series(LineSeries::new(
            tr.rows.iter().map(|r| (r.t, r.ref_p[ax])),
            BLUE.stroke_width(2),
        ))?;
        if text {
            r.label("reference")
                .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLUE.stroke_width(2)));
        }
        let a = chart.draw_series(LineSeries::new(
            tr.rows.iter().map(|r| (r.t, r.p[ax])),
            RED.stroke_width(2),
        ))?;
        if text {
            a.label("actual")
                .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], RED.stroke_width(2)));
            chart
                .draw_series(std::iter::once(PathElement::new(
                    [(0.0, lo), (0.0, lo)],
                    RGBColor(120, 120, 120),
                )))?
                .label("predictive horizons")
                .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], RGBColor(120, 120, 120)));
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::LowerRight)
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()?;
        }
    }
    root.present()?;
    Ok(())
}

fn computation_time(path: &Path, tr: &Trace) -> DrawResult {
    let text = have_font();
    let root = BitMapBackend::new(path, (1000, 500)).into_drawing_area();
    root.fill(&WHITE)?;
    let runs: Vec<_> = tr.runs.iter().filter(|r| r.measured_ct.is_some()).collect();
    let t_end = runs.last().map_or(1.0, |r| r.t).max(1e-3);
    let hi = runs
        .iter()
        .flat_map(|r| [r.estimated_ct, r.measured_ct.unwrap_or(0.0)])
        .fold(1e-3f64, f64::max)
        * 1.2;
    let mut b = ChartBuilder::on(&root);
    b.margin(15);
    if text {
        b.caption(
            "MPC computation time: measured vs estimated",
            ("sans-serif", 20),
        )
        .x_label_area_size(35)
        .y_label_area_size(70);
    }
    let mut chart = b.build_cartesian_2d(0.0..t_end, 0.0..hi)?;
    if text {
        chart
            .configure_mesh()
            .x_desc("t [s]")
            .y_desc("computation time [s]")
            .draw()?;
    } else {
        chart.configure_mesh().x_labels(0).y_labels(0).draw()?;
    }
    let m = chart.draw_series(LineSeries::new(
        runs.iter().map(|r| (r.t, r.measured_ct.unwrap_or(0.0))),
        RED.stroke_width(2),
    ))?;
    if text {
        m.label("measured")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], RED.stroke_width(2)));
    }
    let e = chart.draw_series(LineSeries::new(
        runs.iter().map(|r| (r.t, r.estimated_ct)),
        BLUE.stroke_width(2),
    ))?;
    if text {
        e.label("estimated (moving average)")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLUE.stroke_width(2)));
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
    }
    root.present()?;
    Ok(())
}

fn serde_name<T: serde::Serialize>(v: &T) -> String {
    serde_json::to_value(v)
        .ok()
        .and_then(|v| v.as_str().map(str::to_owned))
        .unwrap_or_default()
}

/// One figure comparing runs of a scenario at several MPC rates (`runs`:
/// rate and trace): the distance of the end-effector (solid) and of the
/// reference (thin) to the target, the force on the holder, and the locking
/// flag, over time; hold intervals shaded.
pub fn planner_rates(path: &Path, runs: &[(f64, Trace)]) -> DrawResult {
    let text = have_font();
    let root = BitMapBackend::new(path, (1200, 1100)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = match (text, runs.first()) {
        (true, Some((_, tr))) => root.titled(
            &format!("{} at several MPC rates", tr.scenario),
            ("sans-serif", 22),
        )?,
        _ => root,
    };
    let panels = root.split_evenly((3, 1));
    let t_end = runs
        .iter()
        .filter_map(|(_, tr)| tr.rows.last().map(|r| r.t))
        .fold(1e-3, f64::max);
    let colours = [
        RGBColor(31, 119, 180),
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
        RGBColor(148, 103, 189),
        RGBColor(255, 127, 14),
    ];
    type Series = fn(&Trace, &TraceRow) -> f64;
    let panel_defs: [(&str, Series, Option<Series>); 3] = [
        (
            "distance to target [m]",
            |tr, r| ((0..3).map(|i| (r.p[i] - tr.target[i]).powi(2)).sum::<f64>()).sqrt(),
            Some(|tr, r| {
                ((0..3)
                    .map(|i| (r.ref_p[i] - tr.target[i]).powi(2))
                    .sum::<f64>())
                .sqrt()
            }),
        ),
        (
            "force on the holder [N]",
            |_, r| (r.force[0].powi(2) + r.force[1].powi(2) + r.force[2].powi(2)).sqrt(),
            None,
        ),
        (
            "reference - actual [m]",
            |_, r| ((0..3).map(|i| (r.ref_p[i] - r.p[i]).powi(2)).sum::<f64>()).sqrt(),
            None,
        ),
    ];
    for (k, (label, f, g)) in panel_defs.iter().enumerate() {
        let hi = runs
            .iter()
            .flat_map(|(_, tr)| {
                tr.rows
                    .iter()
                    .map(move |r| f(tr, r).max(g.map_or(0.0, |g| g(tr, r))))
            })
            .fold(1e-6, f64::max)
            * 1.08;
        let mut b = ChartBuilder::on(&panels[k]);
        b.margin(10);
        if text {
            b.x_label_area_size(30).y_label_area_size(70);
        }
        let mut chart = b.build_cartesian_2d(0.0..t_end, 0.0..hi)?;
        if text {
            chart
                .configure_mesh()
                .x_desc("t [s]")
                .y_desc(*label)
                .light_line_style(WHITE.mix(0.0))
                .draw()?;
        } else {
            chart.configure_mesh().x_labels(0).y_labels(0).draw()?;
        }
        if let Some((_, tr)) = runs.first() {
            for &(a, b) in &tr.holds {
                chart.draw_series(std::iter::once(Rectangle::new(
                    [(a, 0.0), (b.min(t_end), hi)],
                    RGBColor(255, 200, 120).mix(0.25).filled(),
                )))?;
            }
        }
        for (j, (hz, tr)) in runs.iter().enumerate() {
            let c = colours[j % colours.len()];
            if let Some(g) = g {
                chart.draw_series(LineSeries::new(
                    tr.rows.iter().map(|r| (r.t, g(tr, r))),
                    c.mix(0.45).stroke_width(1),
                ))?;
            }
            let s = chart.draw_series(LineSeries::new(
                tr.rows.iter().map(|r| (r.t, f(tr, r))),
                c.stroke_width(2),
            ))?;
            if text {
                s.label(format!("{hz} Hz")).legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 20, y)], c.stroke_width(2))
                });
            }
        }
        if text {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()?;
        }
    }
    root.present()?;
    Ok(())
}
