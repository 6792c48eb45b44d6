//! Bird's-eye pictures of a voxel frame, coloured with SemanticKITTI's class colours, as raw
//! RGB buffers (PNG encoding is left to the caller, so this crate needs no image library).

use lode_geom::VoxelGrid;

/// An RGB picture, row-major, 3 bytes per pixel, row 0 at the top.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Picture {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// `width * height * 3` bytes.
    pub rgb: Vec<u8>,
}

impl Picture {
    fn new(width: usize, height: usize, fill: [u8; 3]) -> Picture {
        Picture {
            width,
            height,
            rgb: fill.iter().copied().cycle().take(width * height * 3).collect(),
        }
    }

    fn put(&mut self, x: usize, y: usize, c: [u8; 3]) {
        if x < self.width && y < self.height {
            let i = (y * self.width + x) * 3;
            self.rgb[i..i + 3].copy_from_slice(&c);
        }
    }

    fn fill_rect(&mut self, x0: usize, y0: usize, w: usize, h: usize, c: [u8; 3]) {
        for y in y0..y0 + h {
            for x in x0..x0 + w {
                self.put(x, y, c);
            }
        }
    }
}

/// SemanticKITTI's colour of a raw class id (`semantic-kitti.yaml`'s `color_map`, converted
/// from BGR to RGB); moving classes share their static class's colour.
pub fn class_colour(raw: u16) -> [u8; 3] {
    match raw {
        1 => [255, 0, 0],
        10 | 252 => [100, 150, 245],
        11 => [100, 230, 245],
        13 | 257 => [100, 80, 250],
        15 => [30, 60, 150],
        16 | 256 => [0, 0, 255],
        18 | 258 => [80, 30, 180],
        20 | 259 => [0, 0, 255],
        30 | 254 => [255, 30, 30],
        31 | 253 => [255, 40, 200],
        32 | 255 => [150, 30, 90],
        40 => [255, 0, 255],
        44 => [255, 150, 255],
        48 => [75, 0, 75],
        49 => [175, 0, 75],
        50 => [255, 200, 0],
        51 => [255, 120, 50],
        52 => [255, 150, 0],
        60 => [150, 255, 170],
        70 => [0, 175, 0],
        71 => [135, 60, 0],
        72 => [150, 240, 80],
        80 => [255, 240, 150],
        81 => [255, 0, 0],
        99 => [50, 255, 255],
        _ => [128, 128, 128],
    }
}

/// 3x5 digit glyphs, one bit per pixel, rows top to bottom.
const DIGITS: [[u8; 5]; 10] = [
    [7, 5, 5, 5, 7],
    [2, 6, 2, 2, 7],
    [7, 1, 7, 4, 7],
    [7, 1, 7, 1, 7],
    [5, 5, 7, 1, 1],
    [7, 4, 7, 1, 7],
    [7, 4, 7, 5, 7],
    [7, 1, 1, 1, 1],
    [7, 5, 7, 5, 7],
    [7, 5, 7, 1, 7],
];

fn draw_number(p: &mut Picture, x0: usize, y0: usize, n: u16, scale: usize, c: [u8; 3]) {
    for (i, ch) in n.to_string().bytes().enumerate() {
        let g = DIGITS[(ch - b'0') as usize];
        for (row, bits) in g.iter().enumerate() {
            for col in 0..3 {
                if bits >> (2 - col) & 1 == 1 {
                    p.fill_rect(x0 + (i * 4 + col) * scale, y0 + row * scale, scale, scale, c);
                }
            }
        }
    }
}

/// Bird's-eye view of voxel frames side by side: each panel shows the top-most non-empty
/// voxel of each column (x up the picture, y to the left, as seen from above), coloured by
/// class and shaded by height; `invalid` columns (every voxel invalid or empty) are drawn
/// dark grey in the panels that pass it. A legend of the classes present, by raw id, runs
/// along the bottom. `scale` pixels per voxel.
pub fn birds_eye(panels: &[(&[u16], Option<&[bool]>)], scale: usize) -> Picture {
    let g = VoxelGrid::SEMANTIC_KITTI;
    let [nx, ny, nz] = g.dims;
    let gap = 4 * scale;
    let legend_h = 12 * scale;
    let pw = ny * scale;
    let width = panels.len() * pw + (panels.len().saturating_sub(1)) * gap;
    let mut pic = Picture::new(width, nx * scale + legend_h, [255, 255, 255]);
    let mut present = std::collections::BTreeSet::new();
    for (pi, (labels, invalid)) in panels.iter().enumerate() {
        let ox = pi * (pw + gap);
        for x in 0..nx {
            for y in 0..ny {
                let top = (0..nz).rev().find(|&z| labels[g.linear([x, y, z])] != 0);
                let c = match top {
                    Some(z) => {
                        let l = labels[g.linear([x, y, z])];
                        present.insert(l);
                        let base = class_colour(l);
                        // Higher voxels brighter: 60% at the bottom layer, 100% at the top.
                        let f = 0.6 + 0.4 * z as f32 / (nz - 1) as f32;
                        base.map(|v| (v as f32 * f) as u8)
                    }
                    None => match invalid {
                        Some(inv) if (0..nz).all(|z| inv[g.linear([x, y, z])]) => [90, 90, 90],
                        _ => [20, 20, 20],
                    },
                };
                // Forward (x) up the picture; left (+y) to the left.
                let px = ox + (ny - 1 - y) * scale;
                let py = (nx - 1 - x) * scale;
                pic.fill_rect(px, py, scale, scale, c);
            }
        }
    }
    // Legend: swatch and raw id for every class shown.
    let mut x = 2 * scale;
    let y = nx * scale + 3 * scale;
    for l in present {
        pic.fill_rect(x, y, 6 * scale, 6 * scale, class_colour(l));
        draw_number(&mut pic, x + 7 * scale, y + scale / 2, l, scale.max(1), [0, 0, 0]);
        x += (8 + 4 * l.to_string().len()) * scale + 2 * scale;
    }
    pic
}
