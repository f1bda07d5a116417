//! Mixed joins: one continuous curve, broken by a jump only where the data show one.
//!
//! The points are split at gaps between neighbouring steps into *pieces*; each piece is a
//! continuous piecewise-linear curve chosen as [`Joins::Continuous`](super::Joins) chooses one
//! (or, for an interior piece of one or two steps, a constant or the line through both: the
//! zero-rate step of a dead zone, isolated by two jumps). A split is kept only if it lowers the
//! information criterion `chi2 + p ln n` of the whole axis with one parameter (where the jump
//! sits) charged beyond the pieces' own: a jump is accepted only where the data demand it, and
//! with none the fit is exactly the continuous one. The finished curve counts
//! [`JUMP_PARAMETERS`] a jump ([`assemble`]) where it is compared with the smooth candidates and
//! in the predicted held-out figure; charging that many in the greedy gain too was measured
//! worse on the Table 2 classes (docs/stage2.md, "What is achievable").
//!
//! Splits are added greedily. The candidates of a round are the gaps whose local jump is most
//! significant: a line through the three steps on each side, extrapolated to the middle of the
//! gap, gives a jump estimate and its standard error; the few gaps with the largest ratio are
//! refitted in full and the best one kept if it pays.

use super::moments::Moments;
use super::{AxisFit, Point, select_continuous};
use crate::calib::budget::{Budget, OutOfBudget};
use crate::calib::segment::Segment;

/// Gaps refitted in full per round.
const CANDIDATES_PER_ROUND: usize = 4;
/// Most jumps an axis may keep.
const MAX_JUMPS: usize = 8;
/// Steps on each side of a gap for its local jump estimate.
const WINDOW: usize = 3;
/// A jump lowers chi2 by about its squared significance and must pay [`JUMP_PARAMETERS`] `ln n`
/// more than a kink, so a gap whose local significance is below `sqrt(JUMP_PARAMETERS ln n)`
/// rarely pays; with thousands of gaps this also keeps the chance gaps (some `n` of them at the
/// 1.5 level) from each costing a full refit.
fn min_local_significance(n: usize) -> f64 {
    (JUMP_PARAMETERS * (n as f64).ln()).sqrt()
}

/// What a split costs beyond the pieces' own parameters. Where the jump sits is one; the other
/// pays for the search: the split is the best of some `n` gaps, and the best of `n` chance gains
/// of one parameter each exceeds `ln n` (the price of one parameter) in a large fraction of
/// sessions without any jump, which the held-out sessions showed as spurious jumps on the
/// continuous Table 2 curve.
const JUMP_PARAMETERS: f64 = 2.0;

/// One piece: the points `first..=last` and its fitted curve.
#[derive(Clone, Debug)]
struct Piece {
    first: usize,
    last: usize,
    segments: Vec<Segment>,
    knots: Vec<f64>,
    chi2: f64,
    parameters: f64,
}

impl Piece {
    fn criterion(&self, log_n: f64) -> f64 {
        self.chi2 + self.parameters * log_n
    }
}

pub(super) fn select(
    points: &[Point],
    min_points: usize,
    max_segments: Option<usize>,
    budget: &Budget,
) -> Result<Option<AxisFit>, OutOfBudget> {
    let n = points.len();
    let log_n = (n as f64).ln();
    let Some(whole) = fit_piece(points, 0, n - 1, min_points, max_segments, budget)? else {
        return Ok(None);
    };
    let mut candidates_report = whole.1;
    let mut pieces = vec![whole.0];
    for _ in 0..MAX_JUMPS {
        budget.check()?;
        let gaps = ranked_gaps(points, &pieces);
        let mut best: Option<(f64, usize, Piece, Piece)> = None;
        for gap in gaps.into_iter().take(CANDIDATES_PER_ROUND) {
            let index = pieces
                .iter()
                .position(|p| p.first <= gap && gap < p.last)
                .expect("a gap inside some piece");
            let piece = &pieces[index];
            let (left_first, right_last) = (piece.first, piece.last);
            let is_first = left_first == 0;
            let is_last = right_last == n - 1;
            // End pieces need a full segment: a lone step at an end would be extrapolated.
            let left_len = gap + 1 - left_first;
            let right_len = right_last - gap;
            if (is_first && left_len < min_points) || (is_last && right_len < min_points) {
                continue;
            }
            let Some((left, _)) =
                fit_piece(points, left_first, gap, min_points, max_segments, budget)?
            else {
                continue;
            };
            let Some((right, _)) = fit_piece(
                points,
                gap + 1,
                right_last,
                min_points,
                max_segments,
                budget,
            )?
            else {
                continue;
            };
            let gain =
                piece.criterion(log_n) - (left.criterion(log_n) + right.criterion(log_n) + log_n);
            if gain > 0.0 && best.as_ref().is_none_or(|b| gain > b.0) {
                best = Some((gain, index, left, right));
            }
        }
        let Some((_, index, left, right)) = best else {
            break;
        };
        pieces.splice(index..=index, [left, right]);
    }
    if pieces.len() > 1 {
        // The per-segment-count candidates describe the unbroken curve only.
        candidates_report.clear();
    }
    Ok(Some(assemble(points, &pieces, candidates_report)))
}

/// Joins the pieces into the segments of the axis: each piece's outer segments reach to the
/// middle of the gap that separates it from the next piece.
fn assemble(points: &[Point], pieces: &[Piece], candidates: Vec<super::Candidate>) -> AxisFit {
    let mut segments = Vec::new();
    let mut knots = Vec::new();
    let last = pieces.len() - 1;
    for (j, piece) in pieces.iter().enumerate() {
        let lo = (j > 0).then(|| gap_middle(points, piece.first - 1));
        let hi = (j < last).then(|| gap_middle(points, piece.last));
        let mut own = piece.segments.clone();
        own[0].lo = lo;
        let end = own.len() - 1;
        own[end].hi = hi;
        segments.extend(own);
        knots.extend(lo);
        knots.extend(piece.knots.iter().copied());
    }
    knots.sort_by(f64::total_cmp);
    knots.dedup();
    AxisFit {
        chi2: pieces.iter().map(|p| p.chi2).sum(),
        // Each jump adds where it sits to the pieces' own parameters.
        parameters: pieces.iter().map(|p| p.parameters).sum::<f64>()
            + JUMP_PARAMETERS * (pieces.len() - 1) as f64,
        segments,
        knots,
        candidates,
    }
}

/// The middle of the gap between point `i` and point `i + 1`.
fn gap_middle(points: &[Point], i: usize) -> f64 {
    0.5 * (points[i].x + points[i + 1].x)
}

/// The piece over `first..=last`, with the continuous selection's candidates when it made one.
fn fit_piece(
    all: &[Point],
    first: usize,
    last: usize,
    min_points: usize,
    max_segments: Option<usize>,
    budget: &Budget,
) -> Result<Option<(Piece, Vec<super::Candidate>)>, OutOfBudget> {
    let points = &all[first..=last];
    let unbounded = |k: f64, b: f64| Segment {
        lo: None,
        hi: None,
        k,
        b,
    };
    let x = |p: &Point| p.x;
    let piece = |segments, knots, chi2, parameters| Piece {
        first,
        last,
        segments,
        knots,
        chi2,
        parameters,
    };
    Ok(Some(match points.len() {
        1 => (
            piece(
                vec![unbounded(0.0, points[0].error)],
                vec![x(&points[0])],
                0.0,
                1.0,
            ),
            Vec::new(),
        ),
        len if len < min_points => {
            let Some((k, b, chi2)) = weighted_line(points) else {
                return Ok(None);
            };
            (
                piece(
                    vec![unbounded(k, b)],
                    vec![x(&points[0]), x(&points[len - 1])],
                    chi2,
                    2.0,
                ),
                Vec::new(),
            )
        }
        _ => match select_continuous(points, min_points, max_segments, budget) {
            Ok(fit) => {
                let m = fit.segments.len();
                (
                    piece(fit.segments, fit.knots, fit.chi2, (2 * m) as f64),
                    fit.candidates,
                )
            }
            Err(super::Stage2Error::OutOfBudget(out)) => return Err(out),
            Err(super::Stage2Error::Unfittable(_)) => return Ok(None),
        },
    }))
}

/// The gaps between neighbouring points, inside pieces, most significant local jump first;
/// gaps below [`min_local_significance`] are left out.
fn ranked_gaps(points: &[Point], pieces: &[Piece]) -> Vec<usize> {
    let n = points.len();
    let threshold = min_local_significance(n);
    let mut scored: Vec<(f64, usize)> = (0..n - 1)
        .filter(|&i| pieces.iter().any(|p| p.first <= i && i < p.last))
        // Two steps at the same output cannot be told apart by a breakpoint between them.
        .filter(|&i| points[i + 1].x > points[i].x)
        .filter_map(|i| {
            let middle = gap_middle(points, i);
            let left = &points[(i + 1).saturating_sub(WINDOW)..=i];
            let right = &points[i + 1..(i + 1 + WINDOW).min(n)];
            let (l, lv) = extrapolate(left, middle)?;
            let (r, rv) = extrapolate(right, middle)?;
            let z = (l - r).abs() / (lv + rv).sqrt();
            (z >= threshold).then_some((z, i))
        })
        .collect();
    scored.sort_by(|a, b| b.0.total_cmp(&a.0));
    scored.into_iter().map(|(_, i)| i).collect()
}

/// The weighted line through the points evaluated at `at`, and the variance of that value; a
/// single point gives its own value.
fn extrapolate(points: &[Point], at: f64) -> Option<(f64, f64)> {
    if points.len() == 1 {
        return Some((points[0].error, points[0].variance));
    }
    let m = Moments::of(points.iter());
    let k = m.slope()?;
    Some((
        m.my + k * (at - m.mx),
        1.0 / m.sw + (at - m.mx).powi(2) / m.sxx,
    ))
}

/// The weighted least-squares line through the points and its chi-square.
fn weighted_line(points: &[Point]) -> Option<(f64, f64, f64)> {
    let m = Moments::of(points.iter());
    let k = m.slope()?;
    let b = m.my - k * m.mx;
    let chi2 = points
        .iter()
        .map(|p| p.weight() * (p.error - k * p.x - b).powi(2))
        .sum();
    Some((k, b, chi2))
}
