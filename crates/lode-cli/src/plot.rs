//! Small line charts as PNG (loss curves, IoU versus threshold): white background, a title,
//! axis labels, round-numbered ticks with a light grid, a legend, and one coloured polyline per
//! series. Text is drawn with the 5x7 bitmap font at the end of this file, scaled by an integer
//! factor, so the charts need no font file or font dependency.

use std::path::Path;

use anyhow::Result;

/// A series: points `(x, y)`, an RGB colour, and the name shown in the legend (an empty
/// name leaves the series out of the legend).
#[derive(Debug, Clone, Copy)]
pub struct Series<'a> {
    /// The points, in the order they are joined.
    pub points: &'a [(f64, f64)],
    /// Line and legend colour.
    pub colour: [u8; 3],
    /// Legend text.
    pub name: &'a str,
}

/// The texts around a chart.
#[derive(Debug, Clone, Copy)]
pub struct ChartLabels<'a> {
    /// Title, above the plot.
    pub title: &'a str,
    /// x axis label, under the tick numbers.
    pub x: &'a str,
    /// y axis label, written bottom to top left of the tick numbers.
    pub y: &'a str,
}

/// Line colours of [`iou_chart`]'s curves, LODE's red first.
pub const CURVE_COLOURS: [[u8; 3]; 6] = [
    [200, 40, 40],
    [40, 80, 200],
    [30, 150, 60],
    [200, 130, 0],
    [140, 50, 170],
    [0, 150, 160],
];

/// The IoU-versus-threshold chart of `lode eval`, `lode demo` and `lode compare`: one curve
/// `(name, [(v_th, IoU %)])` per method in [`CURVE_COLOURS`], and the input's own IoU % as a
/// grey line across the thresholds.
pub fn iou_chart(
    path: &Path,
    curves: &[(&str, Vec<(f64, f64)>)],
    input_iou: f64,
    w: u32,
    h: u32,
) -> Result<()> {
    let (lo, hi) = curves
        .iter()
        .flat_map(|(_, c)| c.iter().map(|p| p.0))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), t| {
            (l.min(t), h.max(t))
        });
    let (lo, hi) = if lo <= hi { (lo, hi) } else { (0.0, 1.0) };
    let input = [(lo, input_iou), (hi, input_iou)];
    let mut series: Vec<Series<'_>> = curves
        .iter()
        .enumerate()
        .map(|(i, (name, c))| Series {
            points: c,
            colour: CURVE_COLOURS[i % CURVE_COLOURS.len()],
            name,
        })
        .collect();
    series.push(Series {
        points: &input,
        colour: [120, 120, 120],
        name: "input",
    });
    line_chart(
        path,
        &ChartLabels {
            title: "IoU versus threshold",
            x: "threshold v_th",
            y: "IoU %",
        },
        &series,
        false,
        w,
        h,
    )?;
    Ok(())
}

/// The loss panel of `lode train`'s `loss.png`: the total loss (red) and the SDF terms (blue)
/// per step, `(step, loss)`, on a log axis, 800 x 400. Returns [`draw_line_chart`]'s picture
/// and ranges.
pub fn draw_loss_chart(total: &[(f64, f64)], sdf: &[(f64, f64)]) -> (image::RgbImage, [f64; 2], [f64; 2]) {
    draw_line_chart(
        &ChartLabels {
            title: "training loss",
            x: "step",
            y: "loss (log)",
        },
        &[
            Series {
                points: total,
                colour: [200, 40, 40],
                name: "total",
            },
            Series {
                points: sdf,
                colour: [40, 80, 200],
                name: "sdf terms",
            },
        ],
        true,
        800,
        400,
    )
}

const TEXT: image::Rgb<u8> = image::Rgb([40, 40, 40]);
const FRAME: image::Rgb<u8> = image::Rgb([120, 120, 120]);
const GRID: image::Rgb<u8> = image::Rgb([225, 225, 225]);

/// Draws the series into a `w x h` PNG; `log_y` plots log10(y) (non-positive values are
/// skipped) with ticks at powers of ten. Returns the data's (x, y) ranges (for `log_y`, y in
/// log10 units); the axes are widened from these to the nearest ticks.
pub fn line_chart(
    path: &Path,
    labels: &ChartLabels<'_>,
    series: &[Series<'_>],
    log_y: bool,
    w: u32,
    h: u32,
) -> Result<([f64; 2], [f64; 2])> {
    let (img, xr, yr) = draw_line_chart(labels, series, log_y, w, h);
    crate::output::save_png(path, &img)?;
    Ok((xr, yr))
}

/// Several charts drawn by [`draw_line_chart`] stacked top to bottom into one PNG.
pub fn stacked_png(path: &Path, panels: &[image::RgbImage]) -> Result<()> {
    let w = panels.iter().map(|p| p.width()).max().unwrap_or(1);
    let h = panels.iter().map(|p| p.height()).sum::<u32>().max(1);
    let mut img = image::RgbImage::from_pixel(w, h, image::Rgb([255, 255, 255]));
    let mut y = 0;
    for p in panels {
        image::imageops::replace(&mut img, p, 0, y as i64);
        y += p.height();
    }
    crate::output::save_png(path, &img)
}

/// [`line_chart`]'s picture, not written: the image and the data's (x, y) ranges.
pub fn draw_line_chart(
    labels: &ChartLabels<'_>,
    series: &[Series<'_>],
    log_y: bool,
    w: u32,
    h: u32,
) -> (image::RgbImage, [f64; 2], [f64; 2]) {
    let ty = |y: f64| {
        if log_y {
            (y > 0.0).then(|| y.log10())
        } else {
            Some(y)
        }
    };
    let mut xr = [f64::INFINITY, f64::NEG_INFINITY];
    let mut yr = [f64::INFINITY, f64::NEG_INFINITY];
    for s in series {
        for &(x, y) in s.points {
            if let Some(y) = ty(y).filter(|y| y.is_finite())
                && x.is_finite()
            {
                xr = [xr[0].min(x), xr[1].max(x)];
                yr = [yr[0].min(y), yr[1].max(y)];
            }
        }
    }
    if !xr[0].is_finite() {
        xr = [0.0, 1.0];
        yr = [0.0, 1.0];
    }
    if xr[1] - xr[0] < 1e-12 {
        xr[1] = xr[0] + 1.0;
    }
    if yr[1] - yr[0] < 1e-12 {
        yr[1] = yr[0] + 1.0;
    }

    // Text scale: 2 (10x14 pixel glyphs) on the usual 600x400 and 800x400 charts, 1 on
    // small ones, more on big ones.
    let s = (w.min(h) / 200).max(1) as i64;
    let line = 10 * s; // one text line: 7 rows of glyph, 2 of descender, 1 of spacing
    let tick = 3 * s;
    let gap = 3 * s;
    let (wi, hi) = (w as i64, h as i64);

    // Top margin: the title row, and the legend on it when both fit, else on a row of its own.
    let legend: Vec<&Series<'_>> = series.iter().filter(|s| !s.name.is_empty()).collect();
    let swatch = 12 * s;
    let legend_w: i64 = legend
        .iter()
        .map(|e| swatch + gap + text_width(e.name, s) + 4 * gap)
        .sum::<i64>()
        - if legend.is_empty() { 0 } else { 4 * gap };
    let title_w = text_width(labels.title, s);
    let legend_own_row = !legend.is_empty() && title_w + 6 * gap + legend_w > wi - 4 * gap;
    let rows = 1 + i64::from(legend_own_row);
    let top = gap + rows * line + gap;
    let bottom = tick + gap + line + gap + line + gap;

    // y ticks first: they set the left margin, which sets the plot width for the x ticks.
    let plot_h = (hi - top - bottom).max(1);
    let max_y_ticks = (plot_h / (3 * line)).clamp(2, 10) as usize;
    let y_ticks = if log_y {
        log_ticks(yr[0], yr[1], max_y_ticks)
    } else {
        linear_ticks(yr[0], yr[1], max_y_ticks)
    };
    let y_label_w = y_ticks.iter().map(|t| text_width(&t.1, s)).max().unwrap_or(0);
    let left = gap + line + gap + y_label_w + gap + tick;
    // The last x tick's number is centred on the right edge of the plot; leave it room. The
    // densest ticks have the longest numbers, so they bound it.
    let x_label_w = linear_ticks(xr[0], xr[1], 10)
        .iter()
        .map(|t| text_width(&t.1, s))
        .max()
        .unwrap_or(0);
    let right = (4 * gap).max(x_label_w / 2 + gap);
    let plot_w = (wi - left - right).max(1);
    let mut max_x_ticks = 10;
    let x_ticks = loop {
        let t = linear_ticks(xr[0], xr[1], max_x_ticks);
        let widest = t.iter().map(|t| text_width(&t.1, s)).max().unwrap_or(0);
        if max_x_ticks <= 2 || (t.len() as i64) * (widest + 4 * gap) <= plot_w {
            break t;
        }
        max_x_ticks -= 1;
    };
    let ax = axis_range(&x_ticks, xr);
    let ay = axis_range(&y_ticks, yr);

    let mut img = image::RgbImage::from_pixel(w, h, image::Rgb([255, 255, 255]));
    let (l, t, r, b) = (
        left as f64,
        top as f64,
        (left + plot_w) as f64,
        (top + plot_h) as f64,
    );
    let px = |x: f64| l + (x - ax[0]) / (ax[1] - ax[0]) * (r - l);
    let py = |y: f64| b - (y - ay[0]) / (ay[1] - ay[0]) * (b - t);

    for (v, text) in &y_ticks {
        let y = py(*v);
        draw_line(&mut img, (l, y), (r, y), GRID);
        draw_line(&mut img, (l - tick as f64, y), (l, y), FRAME);
        let yi = y.round() as i64;
        draw_text(
            &mut img,
            left - tick - gap - text_width(text, s),
            yi - 7 * s / 2,
            text,
            s,
            TEXT,
        );
    }
    for (v, text) in &x_ticks {
        let x = px(*v);
        draw_line(&mut img, (x, t), (x, b), GRID);
        draw_line(&mut img, (x, b), (x, b + tick as f64), FRAME);
        let xi = x.round() as i64;
        draw_text(
            &mut img,
            xi - text_width(text, s) / 2,
            top + plot_h + tick + gap,
            text,
            s,
            TEXT,
        );
    }
    for (a, c) in [
        ((l, t), (r, t)),
        ((r, t), (r, b)),
        ((r, b), (l, b)),
        ((l, b), (l, t)),
    ] {
        draw_line(&mut img, a, c, FRAME);
    }

    // Axis labels, centred on the plot; the y label reads bottom to top.
    let cx = left + plot_w / 2;
    let cy = top + plot_h / 2;
    draw_text(
        &mut img,
        cx - text_width(labels.x, s) / 2,
        hi - gap - line,
        labels.x,
        s,
        TEXT,
    );
    draw_text_up(&mut img, gap, cy + text_width(labels.y, s) / 2, labels.y, s, TEXT);

    // Title on the left of the top row, legend right-aligned on the last top row.
    draw_text(&mut img, left, gap, labels.title, s, TEXT);
    let mut lx = (left + plot_w - legend_w).max(gap);
    let ly = gap + (rows - 1) * line;
    for e in &legend {
        let c = image::Rgb(e.colour);
        let my = ly + 7 * s / 2;
        for d in 0..s.max(2) {
            let yy = (my - s.max(2) / 2 + d) as f64;
            draw_line(&mut img, (lx as f64, yy), ((lx + swatch) as f64, yy), c);
        }
        lx += swatch + gap;
        draw_text(&mut img, lx, ly, e.name, s, c);
        lx += text_width(e.name, s) + 4 * gap;
    }

    for ser in series {
        let pts: Vec<(f64, f64)> = ser
            .points
            .iter()
            .filter_map(|&(x, y)| ty(y).filter(|v| v.is_finite()).map(|y| (px(x), py(y))))
            .collect();
        for w2 in pts.windows(2) {
            draw_line(&mut img, w2[0], w2[1], image::Rgb(ser.colour));
        }
        for &(x, y) in &pts {
            for dx in -1i64..=1 {
                for dy in -1i64..=1 {
                    put(&mut img, x as i64 + dx, y as i64 + dy, image::Rgb(ser.colour));
                }
            }
        }
    }
    (img, xr, yr)
}

/// The drawn axis range: the data range widened to the outermost ticks that enclose it.
fn axis_range(ticks: &[(f64, String)], data: [f64; 2]) -> [f64; 2] {
    let lo = ticks.first().map_or(data[0], |t| t.0.min(data[0]));
    let hi = ticks.last().map_or(data[1], |t| t.0.max(data[1]));
    if hi - lo < 1e-12 { [lo, lo + 1.0] } else { [lo, hi] }
}

/// The smallest round step (1, 2, 2.5 or 5 times a power of ten) that cuts `span` into at
/// most `max_ticks` intervals.
fn nice_step(span: f64, max_ticks: usize) -> f64 {
    let raw = span.abs().max(1e-300) / max_ticks.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 2.5, 5.0, 10.0]
        .into_iter()
        .map(|m| m * mag)
        .find(|&step| step >= raw * (1.0 - 1e-9))
        .unwrap_or(10.0 * mag)
}

/// Ticks at multiples of a round step from at or below `lo` to at or above `hi` (at most
/// `max_ticks + 1` ticks), each with its label.
fn linear_ticks(lo: f64, hi: f64, max_ticks: usize) -> Vec<(f64, String)> {
    let mut step = nice_step(hi - lo, max_ticks);
    // Widening to whole steps can add an interval at each end; step up until it fits.
    while (ceil(hi / step) - floor(lo / step)) as usize > max_ticks.max(1) {
        step = nice_step(step * 1.0001 * max_ticks as f64, max_ticks);
    }
    let (first, last) = (floor(lo / step) as i64, ceil(hi / step) as i64);
    let decimals = decimals_of(step);
    (first..=last)
        .map(|k| {
            let v = k as f64 * step;
            (v, format_tick(v, step, decimals))
        })
        .collect()
}

/// `x.floor()` and `x.ceil()` that treat a quotient within rounding error of a whole number
/// as that number (0.015 / 0.0025 need not come out as exactly 6).
fn floor(x: f64) -> f64 {
    (x + 1e-9).floor()
}

fn ceil(x: f64) -> f64 {
    (x - 1e-9).ceil()
}

/// How many decimals a multiple of `step` needs (0.25 -> 2, 5 -> 0).
fn decimals_of(step: f64) -> usize {
    (0..12)
        .find(|&d| {
            let scaled = step * 10f64.powi(d as i32);
            (scaled - scaled.round()).abs() < 1e-6 * scaled.max(1.0)
        })
        .unwrap_or(12)
}

fn format_tick(v: f64, step: f64, decimals: usize) -> String {
    if v.abs() < step * 1e-6 {
        "0".to_string()
    } else if v.abs() >= 1e6 || step < 1e-4 {
        // 2.5e-5, 3e7: shorter than the decimals, and still exact for round steps.
        let mut e = v.abs().log10().floor() as i32;
        let md = decimals_of((step / 10f64.powi(e)).max(1e-12)).min(4);
        let mut m = v / 10f64.powi(e);
        // log10 may land just under a whole number (1e-5 as 9.99..e-6).
        if format!("{:.md$}", m.abs()).starts_with("10") {
            m /= 10.0;
            e += 1;
        }
        let mant = format!("{m:.md$}");
        let mant = if mant.contains('.') {
            mant.trim_end_matches('0').trim_end_matches('.')
        } else {
            &mant
        };
        format!("{mant}e{e}")
    } else {
        format!("{v:.decimals$}")
    }
}

/// Ticks for a log10 axis (positions in log10 units, `lo..hi` also in log10 units): powers
/// of ten from below `lo` to above `hi`, every one or every few so that there are at most
/// `max_ticks + 1`; when there is room (short ranges), also 2 and 5 times each power of
/// ten, so that a range of a decade or two still has several numbers.
fn log_ticks(lo: f64, hi: f64, max_ticks: usize) -> Vec<(f64, String)> {
    let first = floor(lo) as i32;
    let decades = ((ceil(hi) as i32 - first).max(1)) as usize;
    let every = decades.div_ceil(max_ticks.max(1)).max(1);
    let last = first + (decades.div_ceil(every) * every) as i32;
    // `max_ticks` allows one tick per 1/max_ticks of the axis (three text lines, see
    // `line_chart`). The closest of 1, 2, 5, 10 are 0.3 decade apart; allowing them two
    // thirds of that spacing (two lines) needs 0.3 >= (2/3) decades/max_ticks.
    let with_2_5 = decades as f64 <= 0.45 * max_ticks as f64;
    let mut ticks = Vec::new();
    for e in (first..=last).step_by(every) {
        ticks.push((f64::from(e), log_label(1, e)));
        if with_2_5 && e < last {
            for m in [2, 5] {
                ticks.push((f64::from(e) + f64::from(m).log10(), log_label(m, e)));
            }
        }
    }
    ticks
}

/// `m * 10^e` written as a plain number from 0.01 to 1000, as `me` + `e` outside.
fn log_label(m: u32, e: i32) -> String {
    if (-2..=3).contains(&e) {
        let v = f64::from(m) * 10f64.powi(e);
        let d = (-e).max(0) as usize;
        format!("{v:.d$}")
    } else {
        format!("{m}e{e}")
    }
}

fn put(img: &mut image::RgbImage, x: i64, y: i64, c: image::Rgb<u8>) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, c);
    }
}

fn draw_line(img: &mut image::RgbImage, a: (f64, f64), b: (f64, f64), c: image::Rgb<u8>) {
    let n = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
    for i in 0..=n {
        let t = i as f64 / n as f64;
        put(
            img,
            (a.0 + t * (b.0 - a.0)).round() as i64,
            (a.1 + t * (b.1 - a.1)).round() as i64,
            c,
        );
    }
}

/// Width in pixels of `text` at scale `s`: 6 columns a character (5 of glyph, 1 of spacing),
/// less the spacing after the last one.
fn text_width(text: &str, s: i64) -> i64 {
    let n = text.chars().count() as i64;
    if n == 0 { 0 } else { (6 * n - 1) * s }
}

/// Draws `text` with its top-left corner at `(x, y)`, each font pixel an `s x s` square; capitals
/// and digits fill the first `7 * s` rows, descenders reach `9 * s`.
fn draw_text(img: &mut image::RgbImage, x: i64, y: i64, text: &str, s: i64, c: image::Rgb<u8>) {
    for (i, ch) in text.chars().enumerate() {
        let x0 = x + 6 * s * i as i64;
        for_each_pixel(ch, |gx, gy| {
            fill(img, x0 + gx * s, y + gy * s, s, c);
        });
    }
}

/// Draws `text` turned a quarter turn anticlockwise, reading bottom to top, starting at
/// `(x, y)` (the bottom-left corner of the turned text).
fn draw_text_up(img: &mut image::RgbImage, x: i64, y: i64, text: &str, s: i64, c: image::Rgb<u8>) {
    for (i, ch) in text.chars().enumerate() {
        let y0 = y - 6 * s * i as i64;
        // Glyph column gx goes up the picture, glyph row gy goes right.
        for_each_pixel(ch, |gx, gy| {
            fill(img, x + gy * s, y0 - (gx + 1) * s, s, c);
        });
    }
}

fn fill(img: &mut image::RgbImage, x: i64, y: i64, s: i64, c: image::Rgb<u8>) {
    for dy in 0..s {
        for dx in 0..s {
            put(img, x + dx, y + dy, c);
        }
    }
}

/// Calls `f(column, row)` for each set pixel of the glyph of `ch` (columns 0..5 left to
/// right, rows 0..9 top to bottom); characters without a glyph draw as `?`.
fn for_each_pixel(ch: char, mut f: impl FnMut(i64, i64)) {
    let rows = glyph(ch);
    for (gy, row) in rows.iter().enumerate() {
        for gx in 0..5 {
            if row & (0b10000 >> gx) != 0 {
                f(gx, gy as i64);
            }
        }
    }
}

fn glyph(ch: char) -> [u8; 9] {
    FONT.iter().find(|g| g.0 == ch).map_or(UNKNOWN, |g| g.1)
}

const UNKNOWN: [u8; 9] = [
    0b01110, 0b10001, 0b00001, 0b00010, 0b00100, 0b00000, 0b00100, 0b00000, 0b00000,
];

/// A 5x7 font with descenders: nine rows top to bottom, five bits a row with the leftmost
/// pixel in the high bit. Rows 0 to 6 hold capitals and digits (row 6 is the baseline);
/// rows 7 and 8 only the tails of g, j, p, q, y and the comma.
#[rustfmt::skip]
const FONT: &[(char, [u8; 9])] = &[
    (' ', [0b00000, 0b00000, 0b00000, 0b00000, 0b00000, 0b00000, 0b00000, 0b00000, 0b00000]),
    ('0', [0b01110, 0b10001, 0b10011, 0b10101, 0b11001, 0b10001, 0b01110, 0b00000, 0b00000]),
    ('1', [0b00100, 0b01100, 0b00100, 0b00100, 0b00100, 0b00100, 0b01110, 0b00000, 0b00000]),
    ('2', [0b01110, 0b10001, 0b00001, 0b00010, 0b00100, 0b01000, 0b11111, 0b00000, 0b00000]),
    ('3', [0b11111, 0b00010, 0b00100, 0b00010, 0b00001, 0b10001, 0b01110, 0b00000, 0b00000]),
    ('4', [0b00010, 0b00110, 0b01010, 0b10010, 0b11111, 0b00010, 0b00010, 0b00000, 0b00000]),
    ('5', [0b11111, 0b10000, 0b11110, 0b00001, 0b00001, 0b10001, 0b01110, 0b00000, 0b00000]),
    ('6', [0b00110, 0b01000, 0b10000, 0b11110, 0b10001, 0b10001, 0b01110, 0b00000, 0b00000]),
    ('7', [0b11111, 0b00001, 0b00010, 0b00100, 0b01000, 0b01000, 0b01000, 0b00000, 0b00000]),
    ('8', [0b01110, 0b10001, 0b10001, 0b01110, 0b10001, 0b10001, 0b01110, 0b00000, 0b00000]),
    ('9', [0b01110, 0b10001, 0b10001, 0b01111, 0b00001, 0b00010, 0b01100, 0b00000, 0b00000]),
    ('A', [0b01110, 0b10001, 0b10001, 0b10001, 0b11111, 0b10001, 0b10001, 0b00000, 0b00000]),
    ('B', [0b11110, 0b10001, 0b10001, 0b11110, 0b10001, 0b10001, 0b11110, 0b00000, 0b00000]),
    ('C', [0b01110, 0b10001, 0b10000, 0b10000, 0b10000, 0b10001, 0b01110, 0b00000, 0b00000]),
    ('D', [0b11100, 0b10010, 0b10001, 0b10001, 0b10001, 0b10010, 0b11100, 0b00000, 0b00000]),
    ('E', [0b11111, 0b10000, 0b10000, 0b11110, 0b10000, 0b10000, 0b11111, 0b00000, 0b00000]),
    ('F', [0b11111, 0b10000, 0b10000, 0b11110, 0b10000, 0b10000, 0b10000, 0b00000, 0b00000]),
    ('G', [0b01110, 0b10001, 0b10000, 0b10111, 0b10001, 0b10001, 0b01111, 0b00000, 0b00000]),
    ('H', [0b10001, 0b10001, 0b10001, 0b11111, 0b10001, 0b10001, 0b10001, 0b00000, 0b00000]),
    ('I', [0b01110, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0b01110, 0b00000, 0b00000]),
    ('J', [0b00111, 0b00010, 0b00010, 0b00010, 0b00010, 0b10010, 0b01100, 0b00000, 0b00000]),
    ('K', [0b10001, 0b10010, 0b10100, 0b11000, 0b10100, 0b10010, 0b10001, 0b00000, 0b00000]),
    ('L', [0b10000, 0b10000, 0b10000, 0b10000, 0b10000, 0b10000, 0b11111, 0b00000, 0b00000]),
    ('M', [0b10001, 0b11011, 0b10101, 0b10101, 0b10001, 0b10001, 0b10001, 0b00000, 0b00000]),
    ('N', [0b10001, 0b10001, 0b11001, 0b10101, 0b10011, 0b10001, 0b10001, 0b00000, 0b00000]),
    ('O', [0b01110, 0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b01110, 0b00000, 0b00000]),
    ('P', [0b11110, 0b10001, 0b10001, 0b11110, 0b10000, 0b10000, 0b10000, 0b00000, 0b00000]),
    ('Q', [0b01110, 0b10001, 0b10001, 0b10001, 0b10101, 0b10010, 0b01101, 0b00000, 0b00000]),
    ('R', [0b11110, 0b10001, 0b10001, 0b11110, 0b10100, 0b10010, 0b10001, 0b00000, 0b00000]),
    ('S', [0b01111, 0b10000, 0b10000, 0b01110, 0b00001, 0b00001, 0b11110, 0b00000, 0b00000]),
    ('T', [0b11111, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0b00000, 0b00000]),
    ('U', [0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b01110, 0b00000, 0b00000]),
    ('V', [0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b01010, 0b00100, 0b00000, 0b00000]),
    ('W', [0b10001, 0b10001, 0b10001, 0b10101, 0b10101, 0b10101, 0b01010, 0b00000, 0b00000]),
    ('X', [0b10001, 0b10001, 0b01010, 0b00100, 0b01010, 0b10001, 0b10001, 0b00000, 0b00000]),
    ('Y', [0b10001, 0b10001, 0b10001, 0b01010, 0b00100, 0b00100, 0b00100, 0b00000, 0b00000]),
    ('Z', [0b11111, 0b00001, 0b00010, 0b00100, 0b01000, 0b10000, 0b11111, 0b00000, 0b00000]),
    ('a', [0b00000, 0b00000, 0b01110, 0b00001, 0b01111, 0b10001, 0b01111, 0b00000, 0b00000]),
    ('b', [0b10000, 0b10000, 0b10110, 0b11001, 0b10001, 0b10001, 0b11110, 0b00000, 0b00000]),
    ('c', [0b00000, 0b00000, 0b01110, 0b10000, 0b10000, 0b10001, 0b01110, 0b00000, 0b00000]),
    ('d', [0b00001, 0b00001, 0b01101, 0b10011, 0b10001, 0b10001, 0b01111, 0b00000, 0b00000]),
    ('e', [0b00000, 0b00000, 0b01110, 0b10001, 0b11111, 0b10000, 0b01110, 0b00000, 0b00000]),
    ('f', [0b00110, 0b01001, 0b01000, 0b11100, 0b01000, 0b01000, 0b01000, 0b00000, 0b00000]),
    ('g', [0b00000, 0b00000, 0b01111, 0b10001, 0b10001, 0b10001, 0b01111, 0b00001, 0b01110]),
    ('h', [0b10000, 0b10000, 0b10110, 0b11001, 0b10001, 0b10001, 0b10001, 0b00000, 0b00000]),
    ('i', [0b00100, 0b00000, 0b01100, 0b00100, 0b00100, 0b00100, 0b01110, 0b00000, 0b00000]),
    ('j', [0b00010, 0b00000, 0b00110, 0b00010, 0b00010, 0b00010, 0b00010, 0b10010, 0b01100]),
    ('k', [0b10000, 0b10000, 0b10010, 0b10100, 0b11000, 0b10100, 0b10010, 0b00000, 0b00000]),
    ('l', [0b01100, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0b01110, 0b00000, 0b00000]),
    ('m', [0b00000, 0b00000, 0b11010, 0b10101, 0b10101, 0b10001, 0b10001, 0b00000, 0b00000]),
    ('n', [0b00000, 0b00000, 0b10110, 0b11001, 0b10001, 0b10001, 0b10001, 0b00000, 0b00000]),
    ('o', [0b00000, 0b00000, 0b01110, 0b10001, 0b10001, 0b10001, 0b01110, 0b00000, 0b00000]),
    ('p', [0b00000, 0b00000, 0b11110, 0b10001, 0b10001, 0b10001, 0b11110, 0b10000, 0b10000]),
    ('q', [0b00000, 0b00000, 0b01111, 0b10001, 0b10001, 0b10001, 0b01111, 0b00001, 0b00001]),
    ('r', [0b00000, 0b00000, 0b10110, 0b11001, 0b10000, 0b10000, 0b10000, 0b00000, 0b00000]),
    ('s', [0b00000, 0b00000, 0b01110, 0b10000, 0b01110, 0b00001, 0b11110, 0b00000, 0b00000]),
    ('t', [0b01000, 0b01000, 0b11100, 0b01000, 0b01000, 0b01001, 0b00110, 0b00000, 0b00000]),
    ('u', [0b00000, 0b00000, 0b10001, 0b10001, 0b10001, 0b10011, 0b01101, 0b00000, 0b00000]),
    ('v', [0b00000, 0b00000, 0b10001, 0b10001, 0b10001, 0b01010, 0b00100, 0b00000, 0b00000]),
    ('w', [0b00000, 0b00000, 0b10001, 0b10001, 0b10101, 0b10101, 0b01010, 0b00000, 0b00000]),
    ('x', [0b00000, 0b00000, 0b10001, 0b01010, 0b00100, 0b01010, 0b10001, 0b00000, 0b00000]),
    ('y', [0b00000, 0b00000, 0b10001, 0b10001, 0b10001, 0b10001, 0b01111, 0b00001, 0b01110]),
    ('z', [0b00000, 0b00000, 0b11111, 0b00010, 0b00100, 0b01000, 0b11111, 0b00000, 0b00000]),
    ('.', [0b00000, 0b00000, 0b00000, 0b00000, 0b00000, 0b01100, 0b01100, 0b00000, 0b00000]),
    (',', [0b00000, 0b00000, 0b00000, 0b00000, 0b00000, 0b01100, 0b01100, 0b00100, 0b01000]),
    ('-', [0b00000, 0b00000, 0b00000, 0b11111, 0b00000, 0b00000, 0b00000, 0b00000, 0b00000]),
    ('+', [0b00000, 0b00100, 0b00100, 0b11111, 0b00100, 0b00100, 0b00000, 0b00000, 0b00000]),
    ('%', [0b11000, 0b11001, 0b00010, 0b00100, 0b01000, 0b10011, 0b00011, 0b00000, 0b00000]),
    ('(', [0b00010, 0b00100, 0b01000, 0b01000, 0b01000, 0b00100, 0b00010, 0b00000, 0b00000]),
    (')', [0b01000, 0b00100, 0b00010, 0b00010, 0b00010, 0b00100, 0b01000, 0b00000, 0b00000]),
    ('/', [0b00000, 0b00001, 0b00010, 0b00100, 0b01000, 0b10000, 0b00000, 0b00000, 0b00000]),
    (':', [0b00000, 0b01100, 0b01100, 0b00000, 0b01100, 0b01100, 0b00000, 0b00000, 0b00000]),
    ('=', [0b00000, 0b00000, 0b11111, 0b00000, 0b11111, 0b00000, 0b00000, 0b00000, 0b00000]),
    ('_', [0b00000, 0b00000, 0b00000, 0b00000, 0b00000, 0b00000, 0b11111, 0b00000, 0b00000]),
];

#[cfg(test)]
mod tests {
    use super::*;

    fn lit(img: &image::RgbImage) -> Vec<(u32, u32)> {
        img.enumerate_pixels()
            .filter(|p| p.2.0 != [255, 255, 255])
            .map(|p| (p.0, p.1))
            .collect()
    }

    #[test]
    fn glyph_draws_inside_its_scaled_box() {
        let white = image::Rgb([255, 255, 255]);
        for (ch, s, rows) in [('8', 1, 7), ('A', 2, 7), ('%', 3, 7), ('g', 2, 9)] {
            let mut img = image::RgbImage::from_pixel(40, 40, white);
            draw_text(&mut img, 5, 6, &ch.to_string(), s, TEXT);
            let px = lit(&img);
            assert!(px.len() >= 10 * (s * s) as usize, "{ch}: {} pixels", px.len());
            let s = s as u32;
            for (x, y) in px {
                assert!(
                    (5..5 + 5 * s).contains(&x) && (6..6 + rows * s).contains(&y),
                    "{ch}"
                );
            }
            if rows == 9 {
                assert!(lit(&img).iter().any(|p| p.1 >= 6 + 7 * s), "{ch} has a tail");
            }
        }
        // A space draws nothing; the turned text stays in its turned box.
        let mut img = image::RgbImage::from_pixel(40, 40, white);
        draw_text(&mut img, 5, 5, " ", 2, TEXT);
        assert!(lit(&img).is_empty());
        draw_text_up(&mut img, 5, 30, "1", 2, TEXT);
        for (x, y) in lit(&img) {
            assert!((5..19).contains(&x) && (20..30).contains(&y), "({x}, {y})");
        }
    }

    #[test]
    fn every_listed_character_has_its_own_glyph() {
        let wanted = "0123456789ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz.,-+%()/:=_ ";
        for ch in wanted.chars() {
            assert!(FONT.iter().any(|g| g.0 == ch), "{ch:?}");
            assert!(glyph(ch).iter().all(|r| *r < 32), "{ch:?} wider than 5");
        }
        assert_eq!(FONT.len(), wanted.chars().count(), "no duplicates");
    }

    fn is_round(step: f64) -> bool {
        let m = step / 10f64.powf(step.log10().floor());
        [1.0, 2.0, 2.5, 5.0].iter().any(|r| (m - r).abs() < 1e-9)
    }

    #[test]
    fn tick_steps_are_round() {
        let s = nice_step(0.015, 6);
        assert!((s - 0.0025).abs() < 1e-12, "{s}");
        assert!((nice_step(0.015, 5) - 0.005).abs() < 1e-12);
        assert!((nice_step(2000.0, 5) - 500.0).abs() < 1e-9);
        assert!((nice_step(100.0, 10) - 10.0).abs() < 1e-9);
        for (lo, hi, n) in [
            (0.0, 0.015, 6),
            (0.002, 0.015, 8),
            (3.0, 1234.0, 7),
            (-1.5, 2.0, 5),
        ] {
            let t = linear_ticks(lo, hi, n);
            assert!(t.len() >= 2 && t.len() <= n + 1, "{lo}..{hi}: {t:?}");
            assert!(t[0].0 <= lo + 1e-12 && t[t.len() - 1].0 >= hi - 1e-12, "{t:?}");
            assert!(is_round(t[1].0 - t[0].0), "{t:?}");
        }
        let labels: Vec<String> = linear_ticks(0.0, 0.015, 6).into_iter().map(|t| t.1).collect();
        assert_eq!(
            labels,
            ["0", "0.0025", "0.0050", "0.0075", "0.0100", "0.0125", "0.0150"]
        );
        let labels: Vec<String> = linear_ticks(0.0, 2000.0, 4).into_iter().map(|t| t.1).collect();
        assert_eq!(labels, ["0", "500", "1000", "1500", "2000"]);
    }

    #[test]
    fn log_ticks_sit_on_powers_of_ten() {
        let t = log_ticks(-2.6, 0.3, 8);
        let labels: Vec<&str> = t.iter().map(|t| t.1.as_str()).collect();
        assert_eq!(labels, ["1e-3", "0.01", "0.1", "1", "10"]);
        let t = log_ticks(-0.5, 0.3, 8);
        let labels: Vec<&str> = t.iter().map(|t| t.1.as_str()).collect();
        assert_eq!(labels, ["0.1", "0.2", "0.5", "1", "2", "5", "10"]);
        assert_eq!(log_label(1, 2), "100");
        assert_eq!(log_label(1, 6), "1e6");
        // Nine decades in at most 4 intervals: every third power of ten, ending on one.
        let t: Vec<f64> = log_ticks(-6.2, 2.5, 4).into_iter().map(|t| t.0).collect();
        assert_eq!(t, [-7.0, -4.0, -1.0, 2.0, 5.0]);
        assert_eq!(format_tick(2.5e-5, 2.5e-5, 6), "2.5e-5");
        assert_eq!(format_tick(1e-5, 5e-6, 7), "1e-5");
        assert_eq!(format_tick(-0.0, 0.5, 1), "0");
    }

    #[test]
    fn chart_png_decodes_at_the_requested_size() -> Result<()> {
        // Loss-like data: a decaying curve with deterministic wiggles, on a log axis, and an
        // IoU-like curve on a linear one. The PNGs stay in the temporary folder to look at.
        let total: Vec<(f64, f64)> = (1..=2000)
            .map(|i| {
                let x = i as f64;
                (x, 0.05 + 2.0 / x.sqrt() * (1.0 + 0.3 * (x * 0.7).sin()))
            })
            .collect();
        let sdf: Vec<(f64, f64)> = total.iter().map(|&(x, y)| (x, 0.6 * y)).collect();
        let dir = std::env::temp_dir();
        let loss = dir.join("lode-cli-plot-loss.png");
        let (img, xr, yr) = draw_loss_chart(&total, &sdf);
        crate::output::save_png(&loss, &img)?;
        assert_eq!(xr, [1.0, 2000.0]);
        assert!(yr[0] < yr[1]);
        let img = image::open(&loss)?.to_rgb8();
        assert_eq!(img.dimensions(), (800, 400));
        assert!(img.pixels().any(|p| p.0 == [200, 40, 40]));

        let iou: Vec<(f64, f64)> = (0..14)
            .map(|i| {
                let t = 0.002 + 0.001 * i as f64;
                (t, 30.0 + 15.0 * (-(t - 0.007f64).powi(2) / 2e-5).exp())
            })
            .collect();
        let iou_png = dir.join("lode-cli-plot-iou.png");
        line_chart(
            &iou_png,
            &ChartLabels {
                title: "IoU versus threshold",
                x: "threshold v_th",
                y: "IoU %",
            },
            &[
                Series {
                    points: &iou,
                    colour: [200, 40, 40],
                    name: "LODE",
                },
                Series {
                    points: &[(0.002, 28.0), (0.015, 28.0)],
                    colour: [120, 120, 120],
                    name: "input",
                },
            ],
            false,
            600,
            400,
        )?;
        assert_eq!(image::open(&iou_png)?.to_rgb8().dimensions(), (600, 400));

        // Empty and tiny charts still write a picture.
        let empty = dir.join("lode-cli-plot-empty.png");
        let no_text = ChartLabels {
            title: "",
            x: "",
            y: "",
        };
        line_chart(&empty, &no_text, &[], true, 120, 80)?;
        assert_eq!(image::open(&empty)?.to_rgb8().dimensions(), (120, 80));
        Ok(())
    }
}
