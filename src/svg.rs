//! A small SVG line-chart writer for the convergence plots and the
//! caregiver's session report: axes with round-number ticks, labels, a
//! title and a legend, as plain text a browser or an image viewer opens.
//! Hand-written (about a hundred lines) rather than a plotting crate, so
//! the robot binary carries no font or raster code.

use std::fmt::Write;

/// One line on a panel.
pub struct Series {
    pub name: String,
    pub color: &'static str,
    pub points: Vec<(f64, f64)>,
}

/// One chart panel.
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
}

/// Colours for successive series.
pub const PALETTE: [&str; 6] = [
    "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf",
];

pub(crate) fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// Round-number ticks covering `[lo, hi]`.
pub fn ticks(lo: f64, hi: f64, want: usize) -> Vec<f64> {
    if !(lo.is_finite() && hi.is_finite()) || hi <= lo {
        return vec![lo];
    }
    let raw = (hi - lo) / want.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let start = (lo / step).floor() * step;
    let mut v = Vec::new();
    let mut x = start;
    while x <= hi + step * 0.5 && v.len() < 50 {
        v.push(x);
        x += step;
    }
    v
}

fn fmt_tick(v: f64) -> String {
    let v = if v.abs() < 1e-12 { 0.0 } else { v };
    if v.abs() >= 1000.0 || v == v.trunc() {
        format!("{v:.0}")
    } else if (v * 10.0).fract().abs() < 1e-9 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

/// Renders panels stacked vertically under a document title.
pub fn render(title: &str, panels: &[Panel]) -> String {
    let (w, ph) = (820.0, 320.0);
    // A long title goes on two lines, split before its parenthesis.
    let lines: Vec<&str> = match title.find(" (") {
        Some(i) if title.len() > 60 => vec![&title[..i], title[i..].trim_start()],
        _ => vec![title],
    };
    let top = 30.0 + 22.0 * lines.len() as f64;
    let h = top + ph * panels.len() as f64 + 10.0;
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif">"#
    );
    let _ = writeln!(s, r#"<rect width="100%" height="100%" fill="white"/>"#);
    for (i, line) in lines.iter().enumerate() {
        let size = if i == 0 { 18 } else { 14 };
        let _ = writeln!(
            s,
            r#"<text x="{}" y="{}" font-size="{size}" text-anchor="middle">{}</text>"#,
            w / 2.0,
            28.0 + 22.0 * i as f64,
            esc(line)
        );
    }
    for (i, p) in panels.iter().enumerate() {
        panel(&mut s, p, 0.0, top + ph * i as f64, w, ph);
    }
    s.push_str("</svg>\n");
    s
}

fn panel(s: &mut String, p: &Panel, x0: f64, y0: f64, w: f64, h: f64) {
    let (l, r, t, b) = (x0 + 80.0, x0 + w - 170.0, y0 + 30.0, y0 + h - 50.0);
    let pts = p
        .series
        .iter()
        .flat_map(|se| se.points.iter())
        .filter(|(x, y)| x.is_finite() && y.is_finite());
    let (mut xmin, mut xmax, mut ymin, mut ymax) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (x, y) in pts {
        xmin = xmin.min(*x);
        xmax = xmax.max(*x);
        ymin = ymin.min(*y);
        ymax = ymax.max(*y);
    }
    if xmin > xmax {
        (xmin, xmax, ymin, ymax) = (0.0, 1.0, 0.0, 1.0);
    }
    if xmax - xmin < 1e-12 {
        xmax = xmin + 1.0;
    }
    if ymax - ymin < 1e-12 {
        ymin -= 0.5;
        ymax += 0.5;
    }
    let xt = ticks(xmin, xmax, 8);
    let yt = ticks(ymin, ymax, 6);
    let (xa, xb) = (
        xt.first().copied().unwrap_or(xmin).min(xmin),
        xt.last().copied().unwrap_or(xmax).max(xmax),
    );
    let (ya, yb) = (
        yt.first().copied().unwrap_or(ymin).min(ymin),
        yt.last().copied().unwrap_or(ymax).max(ymax),
    );
    let sx = |x: f64| l + (x - xa) / (xb - xa) * (r - l);
    let sy = |y: f64| b - (y - ya) / (yb - ya) * (b - t);
    let _ = writeln!(
        s,
        r#"<text x="{}" y="{}" font-size="15" text-anchor="middle">{}</text>"#,
        (l + r) / 2.0,
        t - 10.0,
        esc(&p.title)
    );
    for y in &yt {
        let _ = writeln!(
            s,
            r##"<line x1="{l}" y1="{0}" x2="{r}" y2="{0}" stroke="#e5e5e5"/><text x="{1}" y="{2}" font-size="11" text-anchor="end">{3}</text>"##,
            sy(*y),
            l - 6.0,
            sy(*y) + 4.0,
            fmt_tick(*y)
        );
    }
    for x in &xt {
        let _ = writeln!(
            s,
            r##"<line x1="{0}" y1="{b}" x2="{0}" y2="{1}" stroke="#333"/><text x="{0}" y="{2}" font-size="11" text-anchor="middle">{3}</text>"##,
            sx(*x),
            b + 5.0,
            b + 18.0,
            fmt_tick(*x)
        );
    }
    let _ = writeln!(
        s,
        r##"<line x1="{l}" y1="{b}" x2="{r}" y2="{b}" stroke="#333"/><line x1="{l}" y1="{t}" x2="{l}" y2="{b}" stroke="#333"/>"##
    );
    let _ = writeln!(
        s,
        r#"<text x="{}" y="{}" font-size="13" text-anchor="middle">{}</text>"#,
        (l + r) / 2.0,
        b + 38.0,
        esc(&p.x_label)
    );
    let _ = writeln!(
        s,
        r#"<text x="{0}" y="{1}" font-size="13" text-anchor="middle" transform="rotate(-90 {0} {1})">{2}</text>"#,
        x0 + 22.0,
        (t + b) / 2.0,
        esc(&p.y_label)
    );
    for (i, se) in p.series.iter().enumerate() {
        let path: Vec<String> = se
            .points
            .iter()
            .filter(|(x, y)| x.is_finite() && y.is_finite())
            .map(|(x, y)| format!("{:.1},{:.1}", sx(*x), sy(*y)))
            .collect();
        let _ = writeln!(
            s,
            r#"<polyline fill="none" stroke="{}" stroke-width="2" points="{}"/>"#,
            se.color,
            path.join(" ")
        );
        let ly = t + 10.0 + 20.0 * i as f64;
        let _ = writeln!(
            s,
            r#"<line x1="{}" y1="{ly}" x2="{}" y2="{ly}" stroke="{}" stroke-width="3"/><text x="{}" y="{}" font-size="12">{}</text>"#,
            r + 15.0,
            r + 40.0,
            se.color,
            r + 46.0,
            ly + 4.0,
            esc(&se.name)
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_cover() {
        let t = ticks(0.03, 0.97, 5);
        assert!(t[0] <= 0.03 && *t.last().unwrap() >= 0.97, "{t:?}");
        assert_eq!(
            ticks(0.0, 100.0, 5),
            vec![0.0, 20.0, 40.0, 60.0, 80.0, 100.0]
        );
    }

    #[test]
    fn render_escapes_and_has_labels() {
        let p = Panel {
            title: "a<b".into(),
            x_label: "epoch".into(),
            y_label: "sum".into(),
            series: vec![Series {
                name: "x".into(),
                color: PALETTE[0],
                points: vec![(0.0, 1.0), (1.0, f64::NAN), (2.0, 3.0)],
            }],
        };
        let s = render("T", &[p]);
        assert!(s.contains("a&lt;b") && s.contains(">epoch<") && s.contains("<polyline"));
        assert!(!s.contains("NaN"));
    }
}
