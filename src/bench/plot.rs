//! `bench --plot FILE.svg`: a grouped bar chart of a report, one group per scene and ray
//! kind, one bar per backend at its best (its fastest one-thread row by median), the
//! row's min-max spread as an error bar, and native's ratio over Embree above the group.

use super::{fastest, SceneReport};
use plotters::prelude::*;

/// Bar colours: native, Embree.
const COLOURS: [RGBColor; 2] = [RGBColor(0xd9, 0x5f, 0x02), RGBColor(0x1b, 0x9e, 0x77)];

/// One group of the chart: its label, each backend's best (median, min, max) Mrays/s, and
/// native's ratio over Embree where both ran.
struct Group {
    label: String,
    bars: [Option<(f64, f64, f64)>; 2],
    ratio: Option<f64>,
}

fn groups(reports: &[SceneReport]) -> Vec<Group> {
    let many = reports.len() > 1;
    let mut out = Vec::new();
    for r in reports {
        for k in r.kinds.iter().filter(|k| k.rays > 0) {
            let best = |b: &str| {
                fastest(&k.rows, |row| row.backend == b)
                    .map(|row| (row.mrays_per_s, row.spread.min, row.spread.max))
            };
            let short = k.kind.rsplit('/').next().unwrap_or(&k.kind).to_string();
            out.push(Group {
                label: if many {
                    format!("{} · {short}", scene_name(&r.scene))
                } else {
                    short
                },
                bars: [best("native"), best("embree")],
                ratio: k.target.as_ref().map(|t| t.ratio),
            });
        }
    }
    out
}

/// A scene's short name: the file stem of its path.
fn scene_name(s: &str) -> &str {
    let base = s.rsplit('/').next().unwrap_or(s);
    base.split('.').next().unwrap_or(base)
}

/// The chart of `reports` as SVG text (`title` on top).
pub fn svg(reports: &[SceneReport], title: &str) -> Result<String, String> {
    let gs = groups(reports);
    let top = gs
        .iter()
        .flat_map(|g| g.bars.iter().flatten().map(|b| b.2))
        .fold(1.0f64, f64::max)
        * 1.18;
    let width = (160 + 110 * gs.len().max(1)) as u32;
    let mut text = String::new();
    {
        let root = SVGBackend::with_string(&mut text, (width, 480)).into_drawing_area();
        let err = |e: DrawingAreaErrorKind<_>| format!("bench --plot: {e:?}");
        root.fill(&WHITE).map_err(err)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 18))
            .margin(16)
            .x_label_area_size(70)
            .y_label_area_size(60)
            .build_cartesian_2d(0f64..gs.len().max(1) as f64, 0f64..top)
            .map_err(err)?;
        let labels: Vec<String> = gs.iter().map(|g| g.label.clone()).collect();
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(gs.len().max(1) * 2 + 1)
            .x_label_formatter(&|x| {
                let i = x.floor() as usize;
                let centre = (x - i as f64 - 0.5).abs() < 0.01;
                match labels.get(i) {
                    Some(l) if centre => l.clone(),
                    _ => String::new(),
                }
            })
            .y_desc("Mrays/s, one thread (median; bars: min-max)")
            .draw()
            .map_err(err)?;
        for (b, (name, colour)) in ["native", "embree"].iter().zip(COLOURS).enumerate() {
            let bars = gs.iter().enumerate().filter_map(|(i, g)| {
                let (m, _, _) = g.bars[b]?;
                let x0 = i as f64 + 0.12 + 0.38 * b as f64;
                Some(Rectangle::new([(x0, 0.0), (x0 + 0.36, m)], colour.filled()))
            });
            chart
                .draw_series(bars)
                .map_err(err)?
                .label(*name)
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 12, y + 5)], colour.filled())
                });
            let whiskers = gs.iter().enumerate().filter_map(|(i, g)| {
                let (m, lo, hi) = g.bars[b]?;
                let x = i as f64 + 0.30 + 0.38 * b as f64;
                Some(ErrorBar::new_vertical(
                    x,
                    lo,
                    m,
                    hi,
                    BLACK.stroke_width(1),
                    6,
                ))
            });
            chart.draw_series(whiskers).map_err(err)?;
        }
        let ratios = gs.iter().enumerate().filter_map(|(i, g)| {
            let r = g.ratio?;
            let y = g.bars.iter().flatten().map(|b| b.2).fold(0.0, f64::max);
            Some(Text::new(
                format!("{r:.2}×"),
                (i as f64 + 0.36, y + top * 0.03),
                ("sans-serif", 14),
            ))
        });
        chart.draw_series(ratios).map_err(err)?;
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(err)?;
        root.present().map_err(err)?;
    }
    Ok(text)
}
