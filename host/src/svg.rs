//! Plain SVG line plots for the drive reports (no plotting dependency: a few hundred lines of
//! axes, ticks, polylines and legends are all the reports need).

use std::fmt::Write;

/// One line of a plot.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend text.
    pub label: String,
    /// Points (x, y) in data units.
    pub points: Vec<(f64, f64)>,
    /// Stroke colour (SVG colour).
    pub color: String,
    /// Dashed (planned, set values) or solid (actual).
    pub dashed: bool,
    /// A filled area (the points go along its upper edge and back along its lower edge), e.g.
    /// an uncertainty band, instead of a line.
    pub filled: bool,
}

impl Series {
    /// A series.
    pub fn new(label: impl Into<String>, points: Vec<(f64, f64)>, color: &str, dashed: bool) -> Self {
        Series { label: label.into(), points, color: color.to_string(), dashed, filled: false }
    }

    /// The area between `upper` and `lower` (same x values), filled lightly.
    pub fn band(label: impl Into<String>, upper: Vec<(f64, f64)>, lower: Vec<(f64, f64)>, color: &str) -> Self {
        let mut points = upper;
        points.extend(lower.into_iter().rev());
        Series { label: label.into(), points, color: color.to_string(), dashed: false, filled: true }
    }
}

/// A point marked with a cross and a label (e.g. the eye-catcher's p_eye).
#[derive(Debug, Clone)]
pub struct Marker {
    /// Label.
    pub label: String,
    /// Position in data units.
    pub at: (f64, f64),
}

/// One panel: axes with their series.
#[derive(Debug, Clone, Default)]
pub struct Panel {
    /// Panel title.
    pub title: String,
    /// Label of the y axis (with unit).
    pub y_label: String,
    /// Lines.
    pub series: Vec<Series>,
    /// Marked points.
    pub markers: Vec<Marker>,
    /// Figures written in the panel's top left corner (e.g. "RMS 1.2 mm · max 3.4 mm").
    pub note: String,
    /// An x range shaded grey with its label (e.g. the align phase, t < 0).
    pub shade: Option<(f64, f64, String)>,
    /// The least span of the y axis (data units; e.g. 1 for counts), so that a flat series
    /// shows on a readable scale.
    pub min_y_span: f64,
}

/// Distinct colours for series.
pub const PALETTE: [&str; 8] = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf"];

const FONT: &str = "font-family=\"sans-serif\"";

fn esc(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

/// Round tick positions covering [lo, hi] (about `target` of them).
fn ticks(lo: f64, hi: f64, target: f64) -> Vec<f64> {
    let span = (hi - lo).max(1e-12);
    let raw = span / target;
    let mag = 10f64.powf(raw.log10().floor());
    let step =
        [1.0, 2.0, 2.5, 5.0, 10.0].iter().map(|m| m * mag).find(|s| span / s <= target * 1.5).unwrap_or(10.0 * mag);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    (first..=last).map(|i| i as f64 * step).collect()
}

fn tick_label(v: f64, step: f64) -> String {
    // As many decimals as the step needs to be a whole number.
    let mut decimals = 0usize;
    while decimals < 6 {
        let scaled = step * 10f64.powi(decimals as i32);
        if (scaled - scaled.round()).abs() < 1e-6 * scaled.abs().max(1.0) {
            break;
        }
        decimals += 1;
    }
    let s = format!("{v:.decimals$}");
    if s.starts_with('-') && s.trim_start_matches(['-', '0', '.']).is_empty() {
        s[1..].to_string()
    } else {
        s
    }
}

/// Data range of all series and markers, padded; `None` when there are no finite points.
fn range(panel: &Panel) -> Option<((f64, f64), (f64, f64))> {
    let pts = panel.series.iter().flat_map(|s| s.points.iter().copied()).chain(panel.markers.iter().map(|m| m.at));
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for (x, y) in pts.filter(|(x, y)| x.is_finite() && y.is_finite()) {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if !x0.is_finite() {
        return None;
    }
    if y1 - y0 < panel.min_y_span {
        let mid = if y0 >= 0.0 && y0 - (panel.min_y_span - (y1 - y0)) / 2.0 < 0.0 {
            panel.min_y_span / 2.0
        } else {
            (y0 + y1) / 2.0
        };
        (y0, y1) = (mid - panel.min_y_span / 2.0, mid + panel.min_y_span / 2.0);
    }
    let pad = |a: f64, b: f64| {
        let d = (b - a).abs().max(1e-3) * 0.05;
        (a - d, b + d)
    };
    Some((pad(x0, x1), pad(y0, y1)))
}

/// Thins a polyline to at most `max` points (keeps the first and the last).
fn thin(points: &[(f64, f64)], max: usize) -> Vec<(f64, f64)> {
    if points.len() <= max {
        return points.to_vec();
    }
    let step = points.len() as f64 / max as f64;
    let mut out: Vec<(f64, f64)> = (0..max).map(|i| points[(i as f64 * step) as usize]).collect();
    if let Some(last) = points.last() {
        out.push(*last);
    }
    out
}

/// Draws `panel` into the box (left, top, width, height) px, with x range `xr`.
#[allow(clippy::too_many_arguments)]
fn draw_panel(
    out: &mut String,
    panel: &Panel,
    x_label: Option<&str>,
    left: f64,
    top: f64,
    width: f64,
    height: f64,
    xr: (f64, f64),
    yr: (f64, f64),
) {
    let sx = |x: f64| left + (x - xr.0) / (xr.1 - xr.0) * width;
    let sy = |y: f64| top + height - (y - yr.0) / (yr.1 - yr.0) * height;
    let _ = writeln!(out, "<rect x=\"{left:.1}\" y=\"{top:.1}\" width=\"{width:.1}\" height=\"{height:.1}\" fill=\"white\" stroke=\"#444\"/>");
    let xt = ticks(xr.0, xr.1, (width / 90.0).max(2.0));
    let yt = ticks(yr.0, yr.1, (height / 50.0).max(2.0));
    let xstep = if xt.len() > 1 { xt[1] - xt[0] } else { 1.0 };
    let ystep = if yt.len() > 1 { yt[1] - yt[0] } else { 1.0 };
    for &x in &xt {
        let px = sx(x);
        let _ = writeln!(
            out,
            "<line x1=\"{px:.1}\" y1=\"{top:.1}\" x2=\"{px:.1}\" y2=\"{:.1}\" stroke=\"#e4e4e4\"/>",
            top + height
        );
        let _ = writeln!(
            out,
            "<text x=\"{px:.1}\" y=\"{:.1}\" font-size=\"11\" text-anchor=\"middle\" {FONT}>{}</text>",
            top + height + 14.0,
            tick_label(x, xstep)
        );
    }
    for &y in &yt {
        let py = sy(y);
        let _ = writeln!(
            out,
            "<line x1=\"{left:.1}\" y1=\"{py:.1}\" x2=\"{:.1}\" y2=\"{py:.1}\" stroke=\"#e4e4e4\"/>",
            left + width
        );
        let _ = writeln!(
            out,
            "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"11\" text-anchor=\"end\" {FONT}>{}</text>",
            left - 5.0,
            py + 4.0,
            tick_label(y, ystep)
        );
    }
    let _ = writeln!(
        out,
        "<text x=\"{left:.1}\" y=\"{:.1}\" font-size=\"13\" font-weight=\"bold\" {FONT}>{}</text>",
        top - 8.0,
        esc(&panel.title)
    );
    let _ = writeln!(
        out,
        "<text transform=\"translate({:.1},{:.1}) rotate(-90)\" font-size=\"12\" text-anchor=\"middle\" {FONT}>{}</text>",
        left - 48.0,
        top + height / 2.0,
        esc(&panel.y_label)
    );
    if let Some(label) = x_label {
        let _ = writeln!(
            out,
            "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"12\" text-anchor=\"middle\" {FONT}>{}</text>",
            left + width / 2.0,
            top + height + 32.0,
            esc(label)
        );
    }
    let _ = writeln!(out, "<clipPath id=\"c{top:.0}\"><rect x=\"{left:.1}\" y=\"{top:.1}\" width=\"{width:.1}\" height=\"{height:.1}\"/></clipPath>");
    if let Some((a, b, label)) = &panel.shade {
        let (x0, x1) = (sx(a.max(xr.0)), sx(b.min(xr.1)));
        if x1 > x0 {
            let _ = writeln!(
                out,
                "<rect x=\"{x0:.1}\" y=\"{top:.1}\" width=\"{:.1}\" height=\"{height:.1}\" fill=\"#000\" fill-opacity=\"0.07\"/>",
                x1 - x0
            );
            let _ = writeln!(
                out,
                "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"11\" text-anchor=\"middle\" fill=\"#666\" {FONT}>{}</text>",
                (x0 + x1) / 2.0,
                top + height - 6.0,
                esc(label)
            );
        }
    }
    for s in panel.series.iter().filter(|s| s.filled) {
        let pts: Vec<String> = thin(&s.points, 6000)
            .iter()
            .filter(|(x, y)| x.is_finite() && y.is_finite())
            .map(|&(x, y)| format!("{:.1},{:.1}", sx(x), sy(y)))
            .collect();
        if !pts.is_empty() {
            let _ = writeln!(
                out,
                "<polygon clip-path=\"url(#c{top:.0})\" fill=\"{}\" fill-opacity=\"0.18\" stroke=\"none\" points=\"{}\"/>",
                esc(&s.color),
                pts.join(" ")
            );
        }
    }
    for s in panel.series.iter().filter(|s| !s.filled) {
        let pts: Vec<String> = thin(&s.points, 3000)
            .iter()
            .filter(|(x, y)| x.is_finite() && y.is_finite())
            .map(|&(x, y)| format!("{:.1},{:.1}", sx(x), sy(y)))
            .collect();
        if pts.is_empty() {
            continue;
        }
        let dash = if s.dashed { " stroke-dasharray=\"6,4\"" } else { "" };
        let _ = writeln!(
            out,
            "<polyline clip-path=\"url(#c{top:.0})\" fill=\"none\" stroke=\"{}\" stroke-width=\"1.6\"{dash} points=\"{}\"/>",
            esc(&s.color),
            pts.join(" ")
        );
    }
    for m in &panel.markers {
        let (px, py) = (sx(m.at.0), sy(m.at.1));
        let _ = writeln!(
            out,
            "<path d=\"M{:.1},{:.1}L{:.1},{:.1}M{:.1},{:.1}L{:.1},{:.1}\" stroke=\"black\" stroke-width=\"2\"/>",
            px - 5.0,
            py - 5.0,
            px + 5.0,
            py + 5.0,
            px - 5.0,
            py + 5.0,
            px + 5.0,
            py - 5.0
        );
        let _ = writeln!(
            out,
            "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"11\" {FONT}>{}</text>",
            px + 7.0,
            py - 6.0,
            esc(&m.label)
        );
    }
    if !panel.note.is_empty() {
        let _ = writeln!(
            out,
            "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"11\" fill=\"#222\" {FONT}>{}</text>",
            left + 6.0,
            top + 14.0,
            esc(&panel.note)
        );
    }
    // Legend: one row above the panel, right-aligned, off the data.
    let entries: Vec<&Series> = panel.series.iter().filter(|s| !s.label.is_empty()).collect();
    let title_end = left + 7.5 * panel.title.chars().count() as f64 + 16.0;
    let (mut x, mut y) = (left + width, top - 8.0);
    for s in entries.iter().rev() {
        let w = 30.0 + 6.2 * s.label.chars().count() as f64 + 12.0;
        if x - w < title_end && y > top - 20.0 {
            // A second row above the first, clear of the panel's title.
            (x, y) = (left + width, top - 23.0);
        }
        x -= w;
        let dash = if s.dashed { " stroke-dasharray=\"6,4\"" } else { "" };
        let _ = writeln!(
            out,
            "<line x1=\"{x:.1}\" y1=\"{:.1}\" x2=\"{:.1}\" y2=\"{:.1}\" stroke=\"{}\" stroke-width=\"2\"{dash}/>",
            y - 4.0,
            x + 22.0,
            y - 4.0,
            esc(&s.color)
        );
        let _ =
            writeln!(out, "<text x=\"{:.1}\" y=\"{y:.1}\" font-size=\"11\" {FONT}>{}</text>", x + 26.0, esc(&s.label));
    }
}

fn header(width: f64, height: f64, title: &str) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width:.0}\" height=\"{height:.0}\" viewBox=\"0 0 {width:.0} {height:.0}\">"
    );
    let _ = writeln!(out, "<rect width=\"100%\" height=\"100%\" fill=\"#fafafa\"/>");
    let _ = writeln!(
        out,
        "<text x=\"{:.1}\" y=\"24\" font-size=\"16\" text-anchor=\"middle\" font-weight=\"bold\" {FONT}>{}</text>",
        width / 2.0,
        esc(title)
    );
    out
}

/// An x–y plot with equal scales on both axes (paths in the plane).
pub fn xy_plot(title: &str, x_label: &str, panel: &Panel) -> String {
    let ((mut x0, mut x1), (mut y0, mut y1)) = range(panel).unwrap_or(((0.0, 1.0), (0.0, 1.0)));
    let (pw, ph) = (760.0, 560.0);
    // Equal metres per pixel on both axes.
    let scale = ((x1 - x0) / pw).max((y1 - y0) / ph);
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    (x0, x1) = (cx - scale * pw / 2.0, cx + scale * pw / 2.0);
    (y0, y1) = (cy - scale * ph / 2.0, cy + scale * ph / 2.0);
    let (width, height) = (pw + 100.0, ph + 110.0);
    let mut out = header(width, height, title);
    draw_panel(&mut out, panel, Some(x_label), 75.0, 62.0, pw, ph, (x0, x1), (y0, y1));
    out.push_str("</svg>\n");
    out
}

/// Panels stacked over one shared x axis (signals over time).
pub fn stacked(title: &str, x_label: &str, panels: &[Panel]) -> String {
    let xr = panels
        .iter()
        .filter_map(range)
        .map(|(x, _)| x)
        .reduce(|a, b| (a.0.min(b.0), a.1.max(b.1)))
        .unwrap_or((0.0, 1.0));
    let (pw, ph, gap) = (860.0, 150.0, 48.0);
    let n = panels.len().max(1) as f64;
    let (width, height) = (pw + 110.0, 50.0 + n * (ph + gap) + 30.0);
    let mut out = header(width, height, title);
    for (i, p) in panels.iter().enumerate() {
        let top = 62.0 + i as f64 * (ph + gap);
        let yr = range(p).map_or((0.0, 1.0), |(_, y)| y);
        let label = (i + 1 == panels.len()).then_some(x_label);
        draw_panel(&mut out, p, label, 85.0, top, pw, ph, xr, yr);
    }
    out.push_str("</svg>\n");
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_cover_the_range() {
        assert_eq!(ticks(0.0, 10.0, 5.0), vec![0.0, 2.0, 4.0, 6.0, 8.0, 10.0]);
        let t = ticks(-0.37, 0.52, 5.0);
        assert!(t.len() >= 3 && t.len() <= 8, "{t:?}");
        assert!(t.iter().all(|v| (-0.37..=0.52).contains(v)));
        assert_eq!(tick_label(-0.0, 0.2), "0.0");
        assert_eq!(tick_label(0.25, 0.25), "0.25");
    }

    #[test]
    fn a_plot_is_well_formed_svg_with_every_series() {
        let panel = Panel {
            title: "p0,m <planned> & actual".into(),
            y_label: "y [m]".into(),
            series: vec![
                Series::new("planned", vec![(0.0, 0.0), (1.0, 0.5)], "black", true),
                Series::new("actual", vec![(0.0, 0.01), (1.0, 0.49), (f64::NAN, 0.0)], PALETTE[0], false),
            ],
            markers: vec![Marker { label: "p_eye".into(), at: (1.0, -0.5) }],
            note: "RMS 1.0 mm".into(),
            shade: Some((f64::NEG_INFINITY, 0.5, "align".into())),
            min_y_span: 0.0,
        };
        let svg = xy_plot("path", "x [m]", &panel);
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert_eq!(svg.matches("<polyline").count(), 2);
        assert!(svg.contains("&lt;planned&gt; &amp; actual") && svg.contains("p_eye"));
        assert!(!svg.contains("NaN") && !svg.contains("inf"));
        assert!(svg.contains("RMS 1.0 mm") && svg.contains(">align</text>"));
        let s = stacked("speeds", "t [s]", &[panel.clone(), panel]);
        assert_eq!(s.matches("<polyline").count(), 4);
    }
}
