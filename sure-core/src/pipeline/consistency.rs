//! Motion consistency: how far each match's displacement lies from the affine motion of its
//! neighbours, as a variance in cells² (the unit of u_a and u_e).
//!
//! The evidential head sees one fused 1/8 vector per image and cannot tell a wrong coarse cell
//! from a right one (docs/MODEL.md, "The head's own uncertainty"). Its neighbours can: on a
//! smooth surface the matches of nearby cells move by one local affine map, and a wrong cell,
//! or an offset that is off by pixels, leaves that map. This is the local-support test of
//! grid-based motion statistics (GMS) and of the neighbourhood consensus filters, turned into
//! a variance so that it adds to the network's: for match `i`,
//!
//! 1. the neighbours are the other matches whose A point lies in the `(2 R + 1)²` cells around
//!    `i`'s ([`RADIUS_CELLS`] `R` = 3: 7 x 7 cells, 56 input pixels; at most
//!    [`MAX_NEIGHBOURS`], the first found);
//! 2. their displacements `b − a` are fitted with an affine map of `a` by trimmed least
//!    squares: a plain fit, then [`IRLS_ROUNDS`] refits without the neighbours whose residual
//!    exceeds `max(2.5 · median r, 1 px)` ([`TRIM_MEDIANS`], [`TRIM_FLOOR_PX`]), so that a
//!    wrong neighbour does not drag the map (Huber weights, which keep every neighbour, left
//!    0.5 px of bias in the unit test and ranked the val errors with 0.816 against 0.836);
//! 3. the residual `r_i = |(b_i − a_i) − d(a_i)|` of `i` itself (which is left out of its own
//!    fit) gives the variance per axis `r_i² / 2`, in cells²;
//! 4. a match with fewer than [`MIN_NEIGHBOURS`] neighbours, or whose neighbours lie on a line,
//!    has no support and gets [`ISOLATED_VARIANCE`] (`R²` cells²: it could be anywhere in the
//!    window).
//!
//! The test assumes that nearby matches see one surface; at a depth edge a right match can
//! disagree with neighbours on the other surface. Measured on the rendered non-planar pose set
//! as well as on HPatches (docs/MODEL.md, "Network only").
//!
//! It runs on the network's own matches (`sure match --refine none`): the A points are cell
//! centres, so each cell holds at most one match. It uses no allocation (the caller gives a
//! cell-to-match table of the grid's size); the cost is the 48 cells of each window plus
//! three 3 x 3 fits per match: on the 2-core host 1.1 ms for 960 matches of a 40 x 30 grid
//! and 4.9 ms for 3,840 of an 80 x 60 grid, where a scan of every match for the window
//! (the plain twin in the tests) took 8.8 ms for the 960.

use super::Match;
use crate::error::Error;

/// Half side of the neighbourhood, in coarse cells (7 x 7 cells).
pub const RADIUS_CELLS: i32 = 3;
/// Fewest neighbours that give a match support.
pub const MIN_NEIGHBOURS: usize = 6;
/// Most neighbours used (all cells of the window but the match's own).
pub const MAX_NEIGHBOURS: usize = ((2 * RADIUS_CELLS + 1) * (2 * RADIUS_CELLS + 1) - 1) as usize;
/// Trimmed rounds after the plain least-squares fit.
pub const IRLS_ROUNDS: usize = 2;
/// A neighbour whose residual exceeds `max(TRIM_MEDIANS · median, TRIM_FLOOR_PX)` leaves the
/// next round's fit.
pub const TRIM_MEDIANS: f64 = 2.5;
/// See [`TRIM_MEDIANS`]; pixels.
pub const TRIM_FLOOR_PX: f64 = 1.0;
/// The variance of a match without support, cells² (`RADIUS_CELLS²`).
pub const ISOLATED_VARIANCE: f32 = (RADIUS_CELLS * RADIUS_CELLS) as f32;

/// Writes each match's motion-consistency variance (cells² per axis, see the module docs)
/// into `out[i]`. `cell` is the coarse cell side in the matches' pixels (8 for model-input
/// pixels) and `grid` the `(columns, rows)` of cells that the A points lie in; `lookup` is
/// scratch of at least `columns · rows` entries (a cell's match, found in one load where a
/// scan of every match cost `O(n²)`). `out` must be at least as long as `matches`, which
/// must number fewer than 65,535. A non-finite point, or an A point outside the grid, gives
/// [`ISOLATED_VARIANCE`] to itself and is nobody's neighbour; of two matches in one cell, the
/// later is the cell's neighbour of the others.
pub fn motion_variance(
    matches: &[Match],
    cell: f32,
    grid: (usize, usize),
    lookup: &mut [u16],
    out: &mut [f32],
) -> Result<(), Error> {
    let (gw, gh) = grid;
    let cells = gw.checked_mul(gh).ok_or(Error::Unsupported {
        what: "motion consistency: the grid's cell count overflows",
    })?;
    Error::check_output(matches.len(), out.len())?;
    Error::check_output(cells, lookup.len())?;
    if matches.len() >= usize::from(u16::MAX) {
        return Err(Error::Unsupported {
            what: "motion consistency: at most 65,534 matches",
        });
    }
    if !(cell.is_finite() && cell > 0.0) {
        return Err(Error::Unsupported {
            what: "motion consistency: the cell side must be positive and finite",
        });
    }
    let cell_of = |m: &Match| -> Option<(usize, usize)> {
        if !m.a.iter().chain(m.b.iter()).all(|v| v.is_finite()) {
            return None;
        }
        let (x, y) = (libm::floorf(m.a[0] / cell), libm::floorf(m.a[1] / cell));
        // In the grid (the comparisons are false for the values `as` would saturate).
        let inside = x >= 0.0 && y >= 0.0 && x < gw as f32 && y < gh as f32;
        inside.then_some((x as usize, y as usize))
    };
    // 0: no match; else the match's index + 1.
    let lookup = &mut lookup[..cells];
    lookup.fill(0);
    for (i, m) in matches.iter().enumerate() {
        if let Some((x, y)) = cell_of(m) {
            lookup[y * gw + x] = (i + 1) as u16;
        }
    }
    let r = RADIUS_CELLS as usize;
    let mut nb = [0u16; MAX_NEIGHBOURS];
    for (m, o) in matches.iter().zip(out.iter_mut()) {
        *o = ISOLATED_VARIANCE;
        let Some((cx, cy)) = cell_of(m) else {
            continue;
        };
        let mut n = 0;
        for y in cy.saturating_sub(r)..(cy + r + 1).min(gh) {
            for x in cx.saturating_sub(r)..(cx + r + 1).min(gw) {
                let k = lookup[y * gw + x];
                // The window but the match's own cell: at most `MAX_NEIGHBOURS`.
                if k != 0 && (x, y) != (cx, cy) {
                    nb[n] = k - 1;
                    n += 1;
                }
            }
        }
        if n < MIN_NEIGHBOURS {
            continue;
        }
        if let Some(d) = fit_translation_at(m, matches, &nb[..n]) {
            let ex = m.b[0] - m.a[0] - d[0];
            let ey = m.b[1] - m.a[1] - d[1];
            let r2 = ex * ex + ey * ey;
            *o = 0.5 * r2 / (cell * cell);
        }
    }
    Ok(())
}

/// The displacement at `m.a` of the affine motion that `nb` (indices into `all`) fits by
/// trimmed least squares, in pixels; `None` when their A points lie on a line.
fn fit_translation_at(m: &Match, all: &[Match], nb: &[u16]) -> Option<[f32; 2]> {
    // Coordinates relative to `m.a`, so that the fit's constant term is the displacement at
    // `m.a`, in f64 (the normal equations square coordinates of up to 28 px).
    let rel = |j: u16| {
        let q = &all[usize::from(j)];
        let x = f64::from(q.a[0] - m.a[0]);
        let y = f64::from(q.a[1] - m.a[1]);
        let dx = f64::from(q.b[0] - q.a[0]);
        let dy = f64::from(q.b[1] - q.a[1]);
        (x, y, dx, dy)
    };
    let mut w = [1.0f64; MAX_NEIGHBOURS];
    let mut r = [0.0f64; MAX_NEIGHBOURS];
    let mut fit = [[0.0f64; 3]; 2];
    for round in 0..=IRLS_ROUNDS {
        if round > 0 {
            for (k, &j) in nb.iter().enumerate() {
                let (x, y, dx, dy) = rel(j);
                let ex = fit[0][0] * x + fit[0][1] * y + fit[0][2] - dx;
                let ey = fit[1][0] * x + fit[1][1] * y + fit[1][2] - dy;
                r[k] = libm::sqrt(ex * ex + ey * ey);
            }
            let mut sorted = r;
            let s = &mut sorted[..nb.len()];
            s.sort_unstable_by(f64::total_cmp);
            let med = if s.len() % 2 == 1 {
                s[s.len() / 2]
            } else {
                0.5 * (s[s.len() / 2 - 1] + s[s.len() / 2])
            };
            let c = (TRIM_MEDIANS * med).max(TRIM_FLOOR_PX);
            for (wk, &rk) in w.iter_mut().zip(&r[..nb.len()]) {
                *wk = if rk > c { 0.0 } else { 1.0 };
            }
        }
        // Normal equations of [x y 1] · fit = d over the kept neighbours.
        let mut a = [[0.0f64; 3]; 3];
        let mut bx = [0.0f64; 3];
        let mut by = [0.0f64; 3];
        for (k, &j) in nb.iter().enumerate() {
            let (x, y, dx, dy) = rel(j);
            let v = [x, y, 1.0];
            for p in 0..3 {
                for q in 0..3 {
                    a[p][q] += w[k] * v[p] * v[q];
                }
                bx[p] += w[k] * v[p] * dx;
                by[p] += w[k] * v[p] * dy;
            }
        }
        match (solve3(&a, &bx), solve3(&a, &by)) {
            (Some(x), Some(y)) => fit = [x, y],
            // The plain fit failed: the A points lie on a line.
            _ if round == 0 => return None,
            // Too few kept on a later round: the last fit stands.
            _ => break,
        }
    }
    Some([fit[0][2] as f32, fit[1][2] as f32])
}

/// `a x = b` for a symmetric 3 x 3 `a` by Cramer's rule; `None` when `a` is singular relative
/// to its scale (the points on a line).
fn solve3(a: &[[f64; 3]; 3], b: &[f64; 3]) -> Option<[f64; 3]> {
    let det = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(a);
    // The determinant's scale: the product of the diagonal (positive for a weighted Gram
    // matrix); below 1e-9 of it the points are collinear up to rounding.
    let scale = a[0][0] * a[1][1] * a[2][2];
    if !(d.is_finite() && scale > 0.0 && d > 1e-9 * scale) {
        return None;
    }
    let mut x = [0.0f64; 3];
    for (c, xc) in x.iter_mut().enumerate() {
        let mut m = *a;
        for r in 0..3 {
            m[r][c] = b[r];
        }
        *xc = det(&m) / d;
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::vec;
    use std::vec::Vec;

    fn grid(f: impl Fn(f32, f32) -> [f32; 2], w: usize, h: usize) -> [Match; 64] {
        assert!(w * h <= 64);
        let mut out = [Match {
            a: [f32::NAN; 2],
            b: [f32::NAN; 2],
            confidence: 1.0,
            ..Match::default()
        }; 64];
        for y in 0..h {
            for x in 0..w {
                let a = [8.0 * x as f32 + 4.0, 8.0 * y as f32 + 4.0];
                out[y * w + x].a = a;
                out[y * w + x].b = f(a[0], a[1]);
            }
        }
        out
    }

    #[test]
    fn affine_motion_is_consistent_and_an_outlier_is_not() {
        let aff = |x: f32, y: f32| [1.1 * x - 0.2 * y + 13.0, 0.15 * x + 0.9 * y - 5.0];
        let mut ms = grid(aff, 8, 8);
        // One wrong cell (two cells off) and one offset 2 px off.
        ms[27].b[0] += 16.0;
        ms[44].b[1] += 2.0;
        let mut v = [0.0f32; 64];
        motion_variance(&ms, 8.0, (16, 8), &mut [0; 128], &mut v).unwrap();
        // The trimmed fit drops both from the others' fits: those stay near zero.
        for (i, &vi) in v.iter().enumerate() {
            match i {
                27 => assert!((vi - 0.5 * 4.0).abs() < 1e-4, "outlier {vi}"),
                44 => assert!((vi - 0.5 * (2.0f32 / 8.0).powi(2)).abs() < 1e-5, "{vi}"),
                _ => assert!(vi < 1e-8, "match {i}: {vi}"),
            }
        }
    }

    #[test]
    fn isolated_collinear_and_bad_points_get_the_isolated_variance() {
        let id = |x: f32, y: f32| [x, y];
        // One row of 8: collinear A points.
        let ms = grid(id, 8, 1);
        let mut v = [0.0f32; 8];
        motion_variance(&ms[..8], 8.0, (8, 8), &mut [0; 64], &mut v).unwrap();
        assert!(v.iter().all(|&x| x == ISOLATED_VARIANCE));
        // A 2 x 3 block: 5 neighbours each, below MIN_NEIGHBOURS.
        let ms = grid(id, 3, 2);
        let mut v = [0.0f32; 6];
        motion_variance(&ms[..6], 8.0, (8, 8), &mut [0; 64], &mut v).unwrap();
        assert!(v.iter().all(|&x| x == ISOLATED_VARIANCE));
        // A non-finite match is isolated and nobody's neighbour.
        let mut ms = grid(id, 4, 4);
        ms[5].b[1] = f32::INFINITY;
        let mut v = [0.0f32; 16];
        motion_variance(&ms[..16], 8.0, (8, 8), &mut [0; 64], &mut v).unwrap();
        assert_eq!(v[5], ISOLATED_VARIANCE);
        assert!(v.iter().enumerate().all(|(i, &x)| i == 5 || x < 1e-9));
    }

    #[test]
    fn short_output_and_bad_cell_are_errors() {
        let ms = grid(|x, y| [x, y], 4, 4);
        let mut v = [0.0f32; 15];
        assert!(matches!(
            motion_variance(&ms[..16], 8.0, (8, 8), &mut [0; 64], &mut v),
            Err(Error::OutputTooSmall {
                needed: 16,
                got: 15
            })
        ));
        let mut v = [0.0f32; 16];
        let g = (8, 8);
        assert!(motion_variance(&ms[..16], 0.0, g, &mut [0; 64], &mut v).is_err());
        assert!(motion_variance(&ms[..16], f32::NAN, g, &mut [0; 64], &mut v).is_err());
        assert!(matches!(
            motion_variance(&ms[..16], 8.0, g, &mut [0; 63], &mut v),
            Err(Error::OutputTooSmall {
                needed: 64,
                got: 63
            })
        ));
        assert!(motion_variance(&ms[..16], 8.0, (usize::MAX, 2), &mut [0; 64], &mut v).is_err());
        assert!(motion_variance(&[], 8.0, g, &mut [0; 64], &mut []).is_ok());
        assert!(motion_variance(&[], 8.0, (0, 0), &mut [], &mut []).is_ok());
    }

    #[test]
    fn far_cells_are_not_neighbours() {
        // Two 4 x 4 blocks, 10 cells apart, moving differently: each is consistent within
        // itself (if the blocks were neighbours, the fit would mix the two motions).
        let mut ms = grid(|x, y| [x + 3.0, y], 8, 8);
        for m in ms.iter_mut() {
            if m.a[0] > 32.0 || m.a[1] > 32.0 {
                m.a = [f32::NAN; 2];
            }
        }
        let far = grid(|x, y| [x - 20.0, y + 7.0], 4, 4);
        let mut k = 0;
        for m in ms.iter_mut().filter(|m| m.a[0].is_nan()) {
            if k < 16 {
                *m = far[k];
                m.a[0] += 80.0;
                m.b[0] += 80.0;
                k += 1;
            }
        }
        let mut v = [0.0f32; 64];
        motion_variance(&ms, 8.0, (16, 8), &mut [0; 128], &mut v).unwrap();
        for (m, &x) in ms.iter().zip(&v) {
            if m.a[0].is_finite() {
                assert!(x < 1e-6, "{x}");
            }
        }
    }

    /// The plain twin: every other match tested for the window (`O(n²)`), the same fit.
    fn motion_variance_plain(matches: &[Match], cell: f32, grid: (usize, usize)) -> Vec<f32> {
        let cell_of = |m: &Match| {
            let ok = m.a.iter().chain(m.b.iter()).all(|v| v.is_finite());
            let (x, y) = ((m.a[0] / cell).floor(), (m.a[1] / cell).floor());
            (ok && x >= 0.0 && y >= 0.0 && x < grid.0 as f32 && y < grid.1 as f32)
                .then_some((x as i64, y as i64))
        };
        let r = i64::from(RADIUS_CELLS);
        let mut out = vec![ISOLATED_VARIANCE; matches.len()];
        for (i, m) in matches.iter().enumerate() {
            let Some((cx, cy)) = cell_of(m) else { continue };
            // The last match of a cell stands for it, as in the lookup table.
            let nb: Vec<u16> = (0..matches.len())
                .filter(|&j| {
                    cell_of(&matches[j]).is_some_and(|(x, y)| {
                        (x, y) != (cx, cy)
                            && (x - cx).abs() <= r
                            && (y - cy).abs() <= r
                            && !(j + 1..matches.len()).any(|k| cell_of(&matches[k]) == Some((x, y)))
                    })
                })
                .map(|j| j as u16)
                .collect();
            if nb.len() < MIN_NEIGHBOURS {
                continue;
            }
            if let Some(d) = fit_translation_at(m, matches, &nb) {
                let (ex, ey) = (m.b[0] - m.a[0] - d[0], m.b[1] - m.a[1] - d[1]);
                out[i] = 0.5 * (ex * ex + ey * ey) / (cell * cell);
            }
        }
        out
    }

    #[test]
    fn the_cell_table_finds_the_neighbours_that_a_scan_of_every_match_finds() {
        // Random subsets of a 20 x 15 grid in random order (the neighbours' order in the fit
        // is the window's, row by row, in both), wrong cells, duplicates, points off the grid.
        let mut next = crate::quant::testing::xorshift(0x9E37_79B9_7F4A_7C15);
        for case in 0..40 {
            let mut ms = Vec::new();
            for y in 0..15 {
                for x in 0..20 {
                    if next() % 100 < 60 {
                        let a = [8.0 * x as f32 + 4.0, 8.0 * y as f32 + 4.0];
                        let noise = (next() % 1000) as f32 / 500.0 - 1.0;
                        let wrong = if next().is_multiple_of(10) { 24.0 } else { 0.0 };
                        let b = [
                            0.9 * a[0] + 0.1 * a[1] + 5.0 + noise + wrong,
                            1.1 * a[1] - 3.0,
                        ];
                        ms.push(Match {
                            a,
                            b,
                            confidence: 1.0,
                            ..Match::default()
                        });
                    }
                }
            }
            // Sort by cell row-major (the window's order) with a few moved, duplicated or off.
            if case % 2 == 1 && ms.len() > 4 {
                let k = ms.len() / 2;
                let dup = ms[k];
                ms.push(dup);
                ms[1].a = [-5.0, 3.0];
                ms[2].b[0] = f32::NAN;
            }
            let mut got = vec![0.0f32; ms.len()];
            let mut lookup = vec![0u16; 300];
            motion_variance(&ms, 8.0, (20, 15), &mut lookup, &mut got).unwrap();
            let want = motion_variance_plain(&ms, 8.0, (20, 15));
            // The plain twin lists neighbours in match order, the table in window order: the
            // same set, so the same fit up to the sums' rounding.
            for (i, (g, w)) in got.iter().zip(&want).enumerate() {
                assert!(
                    (g - w).abs() <= 1e-4 * w.max(1e-3),
                    "case {case} match {i}: {g} vs {w}"
                );
            }
        }
    }
}
