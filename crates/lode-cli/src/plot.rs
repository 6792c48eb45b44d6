//! Small line charts as PNG (loss curves, IoU versus threshold): white background, grey
//! frame and grid, one coloured polyline per series. No text: the axes' ranges are printed
//! next to the picture's path, and the numbers are in the JSON next to it.

use std::path::Path;

use anyhow::{Context, Result};

/// A series: points `(x, y)` and an RGB colour.
pub struct Series<'a> {
    pub points: &'a [(f64, f64)],
    pub colour: [u8; 3],
}

/// Draws the series into a `w x h` PNG; `log_y` plots log10(y) (non-positive values are
/// skipped). Returns the (x, y) ranges drawn.
pub fn line_chart(
    path: &Path,
    series: &[Series<'_>],
    log_y: bool,
    w: u32,
    h: u32,
) -> Result<([f64; 2], [f64; 2])> {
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
    let mut img = image::RgbImage::from_pixel(w, h, image::Rgb([255, 255, 255]));
    let (m, wf, hf) = (30.0, w as f64, h as f64);
    let px = |x: f64| m + (x - xr[0]) / (xr[1] - xr[0]) * (wf - 2.0 * m);
    let py = |y: f64| hf - m - (y - yr[0]) / (yr[1] - yr[0]) * (hf - 2.0 * m);
    let grey = image::Rgb([200, 200, 200]);
    for i in 0..=4 {
        let gx = m + i as f64 / 4.0 * (wf - 2.0 * m);
        let gy = m + i as f64 / 4.0 * (hf - 2.0 * m);
        draw_line(&mut img, (gx, m), (gx, hf - m), grey);
        draw_line(&mut img, (m, gy), (wf - m, gy), grey);
    }
    for s in series {
        let pts: Vec<(f64, f64)> = s
            .points
            .iter()
            .filter_map(|&(x, y)| ty(y).filter(|v| v.is_finite()).map(|y| (px(x), py(y))))
            .collect();
        for w2 in pts.windows(2) {
            draw_line(&mut img, w2[0], w2[1], image::Rgb(s.colour));
        }
        for &(x, y) in &pts {
            for dx in -1i64..=1 {
                for dy in -1i64..=1 {
                    put(&mut img, x as i64 + dx, y as i64 + dy, image::Rgb(s.colour));
                }
            }
        }
    }
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    img.save(path)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok((xr, yr))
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
