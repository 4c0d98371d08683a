//! Drawing matches: the two images side by side (both at one display height), a line per match
//! coloured by its uncertainty on a green → yellow → red scale, and a legend with a colour bar
//! labelled with the values at its ends and middle, in the spirit of the paper's figures.
//!
//! Lines, squares and dots are imageproc's (`draw_antialiased_line_segment_mut`, the rects).
//! Text uses a built-in 5x7 bitmap font (upper case, digits and a few signs), so drawing needs
//! no font file (imageproc's `draw_text_mut` needs a TrueType font).

use anyhow::{Context, Result};
use image::{GrayImage, Rgb, RgbImage};
use imageproc::drawing::{
    draw_antialiased_line_segment_mut, draw_filled_rect_mut, draw_hollow_rect_mut,
};
use imageproc::pixelops::interpolate;
use imageproc::rect::Rect;
use std::path::Path;

use crate::engine::{Match, Refinement};

/// Which per-match value colours the lines.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ColorBy {
    /// Aleatoric uncertainty u_a (noise in the data).
    Aleatoric,
    /// Epistemic uncertainty u_e (the model's doubt).
    Epistemic,
    /// Coarse confidence (high is good; drawn with the scale reversed).
    Confidence,
}

impl ColorBy {
    fn label(self) -> &'static str {
        match self {
            ColorBy::Aleatoric => "ALEATORIC U_A",
            ColorBy::Epistemic => "EPISTEMIC U_E",
            ColorBy::Confidence => "CONFIDENCE",
        }
    }

    fn value(self, m: &Match) -> f32 {
        match self {
            ColorBy::Aleatoric => m.aleatoric,
            ColorBy::Epistemic => m.epistemic,
            ColorBy::Confidence => m.confidence,
        }
    }
}

/// What to draw: the original images and the matches in their pixel coordinates.
pub struct Scene<'a> {
    /// Image A at its original size.
    pub a: &'a GrayImage,
    /// Image B at its original size.
    pub b: &'a GrayImage,
    /// Matches, `a` in A's pixels and `b` in B's pixels.
    pub matches: &'a [Match],
    /// A title line (model name, counts), upper-cased on drawing.
    pub title: String,
}

/// Display height of the images in the figure (each is scaled to it, keeping its aspect).
const DISPLAY_HEIGHT: u32 = 360;
/// Largest display width of one image.
const MAX_DISPLAY_WIDTH: u32 = 960;
const LEGEND_HEIGHT: u32 = 52;
const GAP: u32 = 8;

/// Green (0) → yellow (0.5) → red (1).
pub fn colormap(t: f32) -> Rgb<u8> {
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        1.0
    };
    let (r, g) = if t < 0.5 {
        (2.0 * t, 1.0)
    } else {
        (1.0, 2.0 * (1.0 - t))
    };
    Rgb([(r * 230.0 + 20.0) as u8, (g * 200.0 + 30.0) as u8, 40])
}

/// The value range shown on the colour bar: the 2nd to 98th percentile of the finite values,
/// so that one outlier does not wash out the colours.
fn value_range(values: &[f32]) -> (f32, f32) {
    let mut v: Vec<f32> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return (0.0, 1.0);
    }
    v.sort_by(f32::total_cmp);
    let q = |p: f32| v[((v.len() - 1) as f32 * p).round() as usize];
    let (lo, hi) = (q(0.02), q(0.98));
    if hi > lo {
        (lo, hi)
    } else {
        (lo, lo + 1e-6_f32.max(lo.abs() * 1e-3))
    }
}

/// Renders the figure.
pub fn render(scene: &Scene, color_by: ColorBy) -> RgbImage {
    // Each image at the display height, unless that makes it wider than MAX_DISPLAY_WIDTH
    // (a very wide panorama): then at that width, and less tall.
    let fit = |img: &GrayImage| -> (f64, u32, u32) {
        let (w, h) = (
            f64::from(img.width().max(1)),
            f64::from(img.height().max(1)),
        );
        let s = (f64::from(DISPLAY_HEIGHT) / h).min(f64::from(MAX_DISPLAY_WIDTH) / w);
        (
            s,
            ((w * s).round() as u32).max(1),
            ((h * s).round() as u32).clamp(1, DISPLAY_HEIGHT),
        )
    };
    let (scale_a, wa, ha) = fit(scene.a);
    let (scale_b, wb, hb) = fit(scene.b);
    let width = (wa + GAP + wb).max(360);
    let title_h = 16;
    let height = title_h + DISPLAY_HEIGHT + LEGEND_HEIGHT;
    let mut canvas = RgbImage::from_pixel(width, height, Rgb([255, 255, 255]));
    let a = image::imageops::resize(scene.a, wa, ha, image::imageops::FilterType::Triangle);
    let b = image::imageops::resize(scene.b, wb, hb, image::imageops::FilterType::Triangle);
    let bx = wa + GAP;
    for (img, ox) in [(&a, 0), (&b, bx)] {
        for (x, y, p) in img.enumerate_pixels() {
            // Dim the photos a little so the lines stand out.
            let v = (u16::from(p.0[0]) * 3 / 4 + 32) as u8;
            canvas.put_pixel(ox + x, title_h + y, Rgb([v, v, v]));
        }
    }
    draw_text(
        &mut canvas,
        4,
        4,
        &scene.title.to_uppercase(),
        Rgb([0, 0, 0]),
        1,
    );

    let values: Vec<f32> = scene.matches.iter().map(|m| color_by.value(m)).collect();
    let (lo, hi) = value_range(&values);
    let reversed = color_by == ColorBy::Confidence;
    // Heavy-tailed uncertainties (u_e often spans decades) are shown on a log scale.
    let log = lo > 0.0 && hi / lo > 20.0;
    let t_of = |v: f32| {
        let t = if log {
            (v.max(lo * 1e-3).ln() - lo.ln()) / (hi.ln() - lo.ln())
        } else {
            (v - lo) / (hi - lo)
        };
        if reversed {
            1.0 - t
        } else {
            t
        }
    };
    // Draw the most uncertain first, so the certain ones end up on top.
    let mut order: Vec<usize> = (0..scene.matches.len()).collect();
    order.sort_by(|&i, &j| t_of(values[j]).total_cmp(&t_of(values[i])));
    for &i in &order {
        let m = &scene.matches[i];
        let pa = (
            m.a[0] as f64 * scale_a,
            m.a[1] as f64 * scale_a + f64::from(title_h),
        );
        let pb = (
            m.b[0] as f64 * scale_b + f64::from(bx),
            m.b[1] as f64 * scale_b + f64::from(title_h),
        );
        let c = colormap(t_of(values[i]));
        draw_line(&mut canvas, pa, pb, c);
        draw_dot(&mut canvas, pa, c);
        // B's end shows the refinement's outcome: a dot where the point was refined (or no
        // refinement ran), an open square where it kept the network's point (flat, border,
        // diverged).
        if kept_network_point(m) {
            draw_square(&mut canvas, pb, c);
        } else {
            draw_dot(&mut canvas, pb, c);
        }
    }
    let any_kept = scene.matches.iter().any(kept_network_point);

    // Legend: a colour bar from low to high uncertainty with three labels under it.
    let ly = title_h + DISPLAY_HEIGHT + 6;
    let bar_x = 110;
    let bar_w = width.saturating_sub(bar_x + 20).clamp(60, 400);
    draw_text(&mut canvas, 4, ly + 2, color_by.label(), Rgb([0, 0, 0]), 1);
    for x in 0..bar_w {
        let t = x as f32 / (bar_w - 1) as f32;
        let c = colormap(t);
        for y in 0..12 {
            put(&mut canvas, (bar_x + x) as i64, (ly + y) as i64, c);
        }
    }
    let (l_lo, l_hi) = if reversed { (hi, lo) } else { (lo, hi) };
    let labels = [
        (0.0, fmt_value(l_lo)),
        (
            0.5,
            fmt_value(if log {
                (l_lo * l_hi).sqrt()
            } else {
                (l_lo + l_hi) / 2.0
            }),
        ),
        (1.0, fmt_value(l_hi)),
    ];
    for (t, s) in labels {
        let tw = text_width(&s, 1);
        let x = (bar_x as f32 + t * (bar_w - 1) as f32) as i64 - tw as i64 / 2;
        let x = x.clamp(0, i64::from(width) - tw as i64 - 1) as u32;
        draw_text(&mut canvas, x, ly + 16, &s, Rgb([0, 0, 0]), 1);
    }
    let note = format!(
        "{} (2-98 PCT RANGE{})",
        if reversed {
            "GREEN = CONFIDENT, RED = UNSURE"
        } else {
            "GREEN = CERTAIN, RED = UNCERTAIN"
        },
        if log { ", LOG SCALE" } else { "" }
    );
    let note = if any_kept {
        format!("{note}; SQUARE = NOT REFINED")
    } else {
        note
    };
    draw_text(&mut canvas, bar_x, ly + 28, &note, Rgb([60, 60, 60]), 1);
    canvas
}

/// The refinement ran on `m` and left the network's point (flat, border, diverged).
fn kept_network_point(m: &Match) -> bool {
    m.refine != Refinement::NOT_RUN && m.refine != Refinement::REFINED
}

/// Renders and writes a PNG.
pub fn write_png(scene: &Scene, color_by: ColorBy, path: &Path) -> Result<()> {
    render(scene, color_by)
        .save_with_format(path, image::ImageFormat::Png)
        .with_context(|| format!("cannot write '{}'", path.display()))
}

fn fmt_value(v: f32) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".to_string()
    } else if !(1e-3..1e4).contains(&a) {
        format!("{v:.2E}")
    } else if a < 0.1 {
        format!("{v:.4}")
    } else {
        format!("{v:.3}")
    }
}

fn put(img: &mut RgbImage, x: i64, y: i64, c: Rgb<u8>) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, c);
    }
}

/// A point as integer pixel coordinates, if finite and within reach of the canvas.
fn pixel(p: (f64, f64)) -> Option<(i32, i32)> {
    let ok = |v: f64| v.is_finite() && v.abs() < 1e6;
    (ok(p.0) && ok(p.1)).then(|| (p.0.round() as i32, p.1.round() as i32))
}

/// An anti-aliased line (imageproc's Xiaolin Wu), slightly transparent.
fn draw_line(img: &mut RgbImage, p0: (f64, f64), p1: (f64, f64), c: Rgb<u8>) {
    if let (Some(a), Some(b)) = (pixel(p0), pixel(p1)) {
        draw_antialiased_line_segment_mut(img, a, b, c, |line, under, w| {
            interpolate(line, under, 0.85 * w)
        });
    }
}

/// An open 7x7 square around `p`.
fn draw_square(img: &mut RgbImage, p: (f64, f64), c: Rgb<u8>) {
    if let Some((x, y)) = pixel(p) {
        draw_hollow_rect_mut(img, Rect::at(x - 3, y - 3).of_size(7, 7), c);
    }
}

/// A filled 3x3 dot at `p`.
fn draw_dot(img: &mut RgbImage, p: (f64, f64), c: Rgb<u8>) {
    if let Some((x, y)) = pixel(p) {
        draw_filled_rect_mut(img, Rect::at(x - 1, y - 1).of_size(3, 3), c);
    }
}

/// 5x7 glyphs, one `u8` per row, bit 4 on the left.
fn glyph(ch: char) -> [u8; 7] {
    match ch {
        '0' => [0x0e, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0e],
        '1' => [0x04, 0x0c, 0x04, 0x04, 0x04, 0x04, 0x0e],
        '2' => [0x0e, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1f],
        '3' => [0x1f, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0e],
        '4' => [0x02, 0x06, 0x0a, 0x12, 0x1f, 0x02, 0x02],
        '5' => [0x1f, 0x10, 0x1e, 0x01, 0x01, 0x11, 0x0e],
        '6' => [0x06, 0x08, 0x10, 0x1e, 0x11, 0x11, 0x0e],
        '7' => [0x1f, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0e, 0x11, 0x11, 0x0e, 0x11, 0x11, 0x0e],
        '9' => [0x0e, 0x11, 0x11, 0x0f, 0x01, 0x02, 0x0c],
        'A' => [0x0e, 0x11, 0x11, 0x1f, 0x11, 0x11, 0x11],
        'B' => [0x1e, 0x11, 0x11, 0x1e, 0x11, 0x11, 0x1e],
        'C' => [0x0e, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0e],
        'D' => [0x1c, 0x12, 0x11, 0x11, 0x11, 0x12, 0x1c],
        'E' => [0x1f, 0x10, 0x10, 0x1e, 0x10, 0x10, 0x1f],
        'F' => [0x1f, 0x10, 0x10, 0x1e, 0x10, 0x10, 0x10],
        'G' => [0x0e, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0f],
        'H' => [0x11, 0x11, 0x11, 0x1f, 0x11, 0x11, 0x11],
        'I' => [0x0e, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0e],
        'J' => [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0c],
        'K' => [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11],
        'L' => [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1f],
        'M' => [0x11, 0x1b, 0x15, 0x15, 0x11, 0x11, 0x11],
        'N' => [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11],
        'O' => [0x0e, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0e],
        'P' => [0x1e, 0x11, 0x11, 0x1e, 0x10, 0x10, 0x10],
        'Q' => [0x0e, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0d],
        'R' => [0x1e, 0x11, 0x11, 0x1e, 0x14, 0x12, 0x11],
        'S' => [0x0f, 0x10, 0x10, 0x0e, 0x01, 0x01, 0x1e],
        'T' => [0x1f, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04],
        'U' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0e],
        'V' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x0a, 0x04],
        'W' => [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0a],
        'X' => [0x11, 0x11, 0x0a, 0x04, 0x0a, 0x11, 0x11],
        'Y' => [0x11, 0x11, 0x11, 0x0a, 0x04, 0x04, 0x04],
        'Z' => [0x1f, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1f],
        '.' => [0, 0, 0, 0, 0, 0x0c, 0x0c],
        ',' => [0, 0, 0, 0, 0x0c, 0x04, 0x08],
        ':' => [0, 0x0c, 0x0c, 0, 0x0c, 0x0c, 0],
        ';' => [0, 0x0c, 0x0c, 0, 0x0c, 0x04, 0x08],
        '-' => [0, 0, 0, 0x1f, 0, 0, 0],
        '+' => [0, 0x04, 0x04, 0x1f, 0x04, 0x04, 0],
        '_' => [0, 0, 0, 0, 0, 0, 0x1f],
        '=' => [0, 0, 0x1f, 0, 0x1f, 0, 0],
        '(' => [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02],
        ')' => [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08],
        '/' => [0x01, 0x01, 0x02, 0x04, 0x08, 0x10, 0x10],
        '%' => [0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03],
        'x' | '*' => [0, 0x11, 0x0a, 0x04, 0x0a, 0x11, 0],
        '>' => [0x08, 0x04, 0x02, 0x01, 0x02, 0x04, 0x08],
        '<' => [0x02, 0x04, 0x08, 0x10, 0x08, 0x04, 0x02],
        ' ' => [0; 7],
        _ => [0x1f, 0x11, 0x11, 0x11, 0x11, 0x11, 0x1f],
    }
}

fn text_width(s: &str, scale: u32) -> u32 {
    s.chars().count() as u32 * 6 * scale
}

/// Draws `s` with its top-left corner at `(x, y)`.
pub fn draw_text(img: &mut RgbImage, x: u32, y: u32, s: &str, c: Rgb<u8>, scale: u32) {
    for (k, ch) in s.chars().enumerate() {
        let g = glyph(ch);
        let ox = x + k as u32 * 6 * scale;
        for (row, bits) in g.iter().enumerate() {
            for col in 0..5 {
                if bits & (0x10 >> col) != 0 {
                    for sy in 0..scale {
                        for sx in 0..scale {
                            put(
                                img,
                                i64::from(ox + col * scale + sx),
                                i64::from(y + row as u32 * scale + sy),
                                c,
                            );
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn m(a: [f32; 2], b: [f32; 2], u: f32) -> Match {
        Match {
            a,
            b,
            confidence: 0.5,
            aleatoric: u,
            epistemic: u,
            ..Match::default()
        }
    }

    #[test]
    fn figure_has_both_images_lines_and_legend() {
        let a = GrayImage::from_pixel(320, 240, image::Luma([100]));
        let b = GrayImage::from_pixel(160, 120, image::Luma([100]));
        let matches = [
            m([10.0, 10.0], [150.0, 110.0], 0.0),
            m([300.0, 20.0], [5.0, 5.0], 1.0),
            // Drawn nowhere, and no panic: a non-finite point and one far off the canvas.
            m([f32::NAN, 10.0], [5.0, 5.0], 0.5),
            m([1e9, -1e9], [5.0, 5.0], 0.5),
        ];
        let scene = Scene {
            a: &a,
            b: &b,
            matches: &matches,
            title: "test".into(),
        };
        let img = render(&scene, ColorBy::Aleatoric);
        // Both images at 360 px height: 480 + 8 + 480 wide.
        assert_eq!(img.width(), 480 + GAP + 480);
        assert_eq!(img.height(), 16 + DISPLAY_HEIGHT + LEGEND_HEIGHT);
        // The certain match's end in A is green, the uncertain one's is red.
        let p = img.get_pixel(15, 16 + 15);
        assert_eq!(*p, colormap(0.0));
        let q = img.get_pixel(450, 16 + 30);
        assert_eq!(*q, colormap(1.0));
        // The colour bar starts green and ends red.
        let ly = 16 + DISPLAY_HEIGHT + 6 + 5;
        assert_eq!(*img.get_pixel(110, ly), colormap(0.0));
    }

    #[test]
    fn heavy_tails_use_a_log_scale() {
        let a = GrayImage::from_pixel(320, 240, image::Luma([100]));
        // 1, 10, …, 1e4: on a log scale the middle value sits in the middle of the bar.
        let matches: Vec<Match> = (0..5)
            .map(|k| {
                let y = 20.0 + 40.0 * k as f32;
                m([20.0 + 60.0 * k as f32, y], [300.0, y], 10f32.powi(k))
            })
            .collect();
        let scene = Scene {
            a: &a,
            b: &a,
            matches: &matches,
            title: String::new(),
        };
        let img = render(&scene, ColorBy::Epistemic);
        let mid = img.get_pixel((140.0 * 1.5) as u32, 16 + 150);
        assert_eq!(*mid, colormap(0.5));
    }

    #[test]
    fn very_wide_images_stay_bounded() {
        let a = GrayImage::from_pixel(16_000, 8, image::Luma([100]));
        let matches = [m([8000.0, 4.0], [8000.0, 4.0], 0.5)];
        let scene = Scene {
            a: &a,
            b: &a,
            matches: &matches,
            title: "wide".into(),
        };
        let img = render(&scene, ColorBy::Aleatoric);
        assert_eq!(img.width(), 2 * MAX_DISPLAY_WIDTH + GAP);
        assert_eq!(img.height(), 16 + DISPLAY_HEIGHT + LEGEND_HEIGHT);
    }

    #[test]
    fn colormap_ends() {
        assert_eq!(colormap(0.0), Rgb([20, 230, 40]));
        assert_eq!(colormap(1.0), Rgb([250, 30, 40]));
        assert_eq!(colormap(f32::NAN), colormap(1.0));
    }

    #[test]
    fn value_labels() {
        assert_eq!(fmt_value(0.0), "0");
        assert_eq!(fmt_value(0.0123), "0.0123");
        assert_eq!(fmt_value(1.5), "1.500");
        assert_eq!(fmt_value(2.5e-5), "2.50E-5");
    }
}
