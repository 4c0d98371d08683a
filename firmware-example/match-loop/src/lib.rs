//! The match loop of the `sure` firmware, shared by every image: QEMU's `mps2-an500`
//! (`firmware-example`, the tested reference) and the STM32H743 board
//! (`firmware-example/stm32h7`). A change here is exercised by the QEMU tests for both.
//!
//! Frames come from a [`Capture`] (double-buffered DMA); the first frame becomes the keyframe,
//! each next frame is matched to it by sure-core's int8 [`QuantMatcher`] in refined keyframe
//! mode (the network, then the sub-pixel refinement against the keyframe's pixels, then the
//! filter on the final uncertainties: the output of `sure match`, bit for bit), and a frame
//! whose match count falls below the threshold becomes the next keyframe. Per frame it logs
//! (defmt) the match count, what the refinement did, the median u_a and u_e, the cost per
//! stage (`refine` is its own stage) and in total, in the board's [`Clock`] unit (instructions
//! under QEMU, cycles from the DWT on the board), and the time at 480 MHz; a [`ResultSink`]
//! gets each pair's matches (a host file under QEMU).
//!
//! A capture fault (timeout, short or torn frame, interface error) does not stop the loop: the
//! frame is dropped, the fault is logged (`fault: frame=N kind=K`) and counted by class, and
//! the next capture goes on. The keyframe is dropped (the next good frame becomes the keyframe)
//! after [`LoopConfig::rekey_after_faults`] faults in a row, or when setting it failed. Frames
//! are numbered by capture, dropped ones included ([`Capture::captures`]), so the frame numbers
//! of the `pair` lines have a gap where a frame was dropped. Only a state no later capture can
//! mend ([`Outcome::Fatal`]) ends the loop with an error.
#![no_std]
#![deny(unsafe_code)]

pub mod stack;

use embedded_hal::delay::DelayNs;
use sure_camera::dma::{self, CameraDma, Capture, Fault};
use sure_core::blob::Model;
use sure_core::kernels::quantile::rank::{from_total_key, key_of_rank, total_key};
use sure_core::pipeline::{Frame, Match};
use sure_core::quantized::{Precision, QuantMatcher, Stage, Trace};
use sure_core::refine::{RefineParams, RefineStats};
use sure_geometry::homography::{self as hg, Correspondences, Ransac, RansacParams};
use sure_geometry::pose::{self, Calibrated, Intrinsics, Pose, PoseParams};

/// Clock of the product MCU (STM32H7-class Cortex-M7) for the time estimate.
pub const TARGET_HZ: u64 = 480_000_000;

/// The board's cost counter.
pub trait Clock {
    /// What one count is, as the log names it: `insns` (QEMU `-icount`) or `cycles` (DWT).
    const UNIT: &'static str;
    /// A reading of the free-running counter (monotonic, in the counter's own ticks).
    fn now(&self) -> u64;
    /// [`UNIT`](Self::UNIT)s in `ticks` ticks of [`now`](Self::now).
    fn counts(&self, ticks: u64) -> u64;
}

/// What the loop fitted to a pair's matches: `None` with the fit switched off.
pub type HomographyFit = Option<Result<Ransac<f32>, sure_geometry::Error>>;

/// The relative pose the loop fitted to a pair's matches: `None` without intrinsics.
pub type PoseFit = Option<Result<Pose<f32>, sure_geometry::Error>>;

/// What the loop fitted to one pair.
#[derive(Clone, Copy, Debug)]
pub struct Geometry {
    /// The homography (planar scenes, downward-looking drones).
    pub homography: HomographyFit,
    /// The relative pose (calibrated cameras).
    pub pose: PoseFit,
}

/// Where each pair's matches go (a host file under QEMU; nowhere on a board without storage).
pub trait ResultSink {
    /// Takes the matches of frame `seq` against keyframe `key` and the geometry fitted to
    /// them.
    fn write(&mut self, key: u32, seq: u32, matches: &[Match], geometry: &Geometry);
}

/// A [`ResultSink`] that keeps nothing: the log alone reports the pairs.
pub struct NoResults;

impl ResultSink for NoResults {
    fn write(&mut self, _key: u32, _seq: u32, _matches: &[Match], _g: &Geometry) {}
}

/// RANSAC's cap on the target: enough for an inlier ratio down to about 0.32 at 0.995
/// confidence (the adaptive stop needs fewer above it; the loop's refined, filtered matches are
/// mostly above 0.9), and a bound on the cost of a pair that failed (about 21 k instructions
/// per hypothesis on 264 matches, measured).
pub const MAX_HYPOTHESES: usize = 500;

/// The homography fit of each pair (keyframe to frame), on the matches the loop outputs.
#[derive(Clone, Copy, Debug)]
pub struct HomographyConfig {
    /// RANSAC's settings (threshold in pixels of the frame).
    pub params: RansacParams<f32>,
    /// Weight the least-squares steps by the matches' inverse variances
    /// (`1 / (u_a + u_e)`, [`hg::MATCH_VARIANCE_FLOOR`]): on the val split at S = 240 it
    /// raised the homography AUC@5 from 86.6 to 89.5 (docs/FIRMWARE.md).
    pub weighted: bool,
}

impl HomographyConfig {
    /// The evaluation protocol's threshold for a `width x height` frame (`max(1, 3 S / 480)`
    /// px, S the short side: 1.5 px at QVGA), seed 0, weights on, at most
    /// [`MAX_HYPOTHESES`] hypotheses.
    pub fn new(width: usize, height: usize) -> Self {
        let s = width.min(height) as f32;
        HomographyConfig {
            params: RansacParams {
                threshold: (3.0 * s / 480.0).max(1.0),
                seed: 0,
                max_iterations: MAX_HYPOTHESES,
                ..RansacParams::default()
            },
            weighted: true,
        }
    }

    /// Fits the homography that maps the A points of `matches` to their B points.
    pub fn fit(&self, matches: &[Match]) -> Result<Ransac<f32>, sure_geometry::Error> {
        let c = MatchPoints {
            matches,
            weighted: self.weighted,
        };
        hg::ransac(&c, &self.params, None)
    }
}

/// RANSAC's cap for the relative pose on the target. Eight-point samples need more
/// hypotheses than the homography's four at the same inlier ratio (38 at 0.8, 408 at 0.6 for
/// 0.999 confidence); the cap bounds a failed pair's cost.
pub const MAX_POSE_HYPOTHESES: usize = 300;
/// The planar start's homography hypotheses on the target (`PoseParams::planar_iterations`):
/// 32 suffice at an inlier ratio of 0.6 (0.999 confidence), a planar scene's ratio is higher.
pub const PLANAR_HYPOTHESES: usize = 100;
/// Levenberg-Marquardt steps of each refit on the target (the host's 20 rarely run past 10).
pub const POSE_LM_STEPS: usize = 10;
/// Most matches the relative-pose fit reads: above it, this many spread evenly over the
/// matches (which come ordered by A cell, so evenly over the keyframe). The fit's cost grows
/// with its matches at every hypothesis (at the 300-hypothesis cap about 0.1 M instructions
/// per match): a QVGA pair gives up to about 900 matches (700 at a lower coarse threshold on
/// the rendered pose set, 50 M), and eight-point hypotheses need far fewer.
pub const MAX_POSE_MATCHES: usize = 320;

/// The relative-pose fit of each pair, for a calibrated camera (`intrinsics=` on the QEMU
/// command line): sure-geometry's essential-matrix RANSAC (eight-point, LO, the homography
/// start for planar scenes, Sampson LM) in f32 on the matches the loop outputs.
#[derive(Clone, Copy, Debug)]
pub struct PoseConfig {
    /// RANSAC's settings (threshold in normalised image units).
    pub params: PoseParams<f32>,
    /// The camera, pixel centres at integer coordinates (OpenCV's convention).
    pub intrinsics: Intrinsics<f32>,
    /// Weight the least-squares steps by the matches' inverse variances (as the homography).
    pub weighted: bool,
}

impl PoseConfig {
    /// The evaluation protocol's settings (`sure eval pose`: 0.5 px over the focal length),
    /// seed 0, at most [`MAX_POSE_HYPOTHESES`] (and [`PLANAR_HYPOTHESES`], [`POSE_LM_STEPS`]),
    /// unweighted (on the rendered pose set the
    /// weights did not help, docs/FIRMWARE.md).
    pub fn new(intrinsics: Intrinsics<f32>) -> Self {
        PoseConfig {
            params: PoseParams {
                threshold: pose::threshold_from_pixels(0.5, &intrinsics, &intrinsics),
                seed: 0,
                max_iterations: MAX_POSE_HYPOTHESES,
                planar_iterations: PLANAR_HYPOTHESES,
                lm_iterations: POSE_LM_STEPS,
                ..PoseParams::default()
            },
            intrinsics,
            weighted: true,
        }
    }

    /// Fits the relative pose of the frame to the keyframe (`X_frame = R X_key + t`): the A
    /// points of `matches` are the keyframe's, the B points the frame's.
    pub fn fit(&self, matches: &[Match]) -> Result<Pose<f32>, sure_geometry::Error> {
        let c = SpreadMatches {
            matches,
            weighted: self.weighted,
            limit: MAX_POSE_MATCHES,
        };
        // The matches put pixel centres at i + 0.5, the intrinsics at i.
        let k = self.intrinsics.for_half_pixel_centres();
        pose::ransac(&Calibrated::new(&c, k, k), &self.params, None)
    }
}

/// The matches as correspondences, read in place (no copy).
pub struct MatchPoints<'m> {
    /// The matches.
    pub matches: &'m [Match],
    /// Inverse-variance weights (else every match weighs 1).
    pub weighted: bool,
}

impl Correspondences<f32> for MatchPoints<'_> {
    fn len(&self) -> usize {
        self.matches.len()
    }
    fn src(&self, i: usize) -> [f32; 2] {
        self.matches[i].a
    }
    fn dst(&self, i: usize) -> [f32; 2] {
        self.matches[i].b
    }
    fn weight(&self, i: usize) -> f32 {
        weight(&self.matches[i], self.weighted)
    }
}

/// At most `limit` of the matches, spread evenly, read in place: correspondence `i` is match
/// `i n / limit` of the `n` when there are more (the relative pose's input,
/// [`MAX_POSE_MATCHES`]). A type of its own, so that the homography's reads stay plain.
pub struct SpreadMatches<'m> {
    /// The matches.
    pub matches: &'m [Match],
    /// Inverse-variance weights (else every match weighs 1).
    pub weighted: bool,
    /// Most correspondences.
    pub limit: usize,
}

impl SpreadMatches<'_> {
    fn at(&self, i: usize) -> &Match {
        let n = self.matches.len();
        if n <= self.limit {
            &self.matches[i]
        } else {
            &self.matches[i * n / self.limit]
        }
    }
}

impl Correspondences<f32> for SpreadMatches<'_> {
    fn len(&self) -> usize {
        self.matches.len().min(self.limit)
    }
    fn src(&self, i: usize) -> [f32; 2] {
        self.at(i).a
    }
    fn dst(&self, i: usize) -> [f32; 2] {
        self.at(i).b
    }
    fn weight(&self, i: usize) -> f32 {
        weight(self.at(i), self.weighted)
    }
}

/// `1 / (u_a + u_e)` (floored) when `weighted`, else 1.
#[inline(always)]
fn weight(m: &Match, weighted: bool) -> f32 {
    if weighted {
        hg::inverse_variance_weight(m.aleatoric + m.epistemic, hg::MATCH_VARIANCE_FLOOR)
    } else {
        1.0
    }
}

/// What the loop makes of a capture error; the board's camera decides
/// (`classify` of [`run`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    /// The stream has no more frames (a file under QEMU): the loop ends.
    EndOfStream,
    /// One capture went wrong (injected or not), in this class: drop the frame, go on.
    Fault(Fault),
    /// No later capture can succeed (every buffer lent out, a foreign frame, a wrong buffer
    /// size).
    Fatal,
}

/// The loop's settings.
#[derive(Clone, Copy, Debug)]
pub struct LoopConfig {
    /// Frame size (pixels), as the matcher was built for.
    pub width: usize,
    pub height: usize,
    /// Re-key when a frame gives fewer matches than this.
    pub min_matches: usize,
    /// The refinement (`None`: the network's own matches and filter, the paper's pipeline).
    pub refine: Option<RefineParams>,
    /// Longest wait for one frame from the camera, in microseconds.
    pub frame_timeout_us: u32,
    /// After this many capture faults in a row the keyframe is dropped: the scene may have
    /// moved on, and the next good frame becomes the keyframe.
    pub rekey_after_faults: u32,
    /// The homography fit of each pair (`None`: matches only).
    pub homography: Option<HomographyConfig>,
    /// The relative-pose fit of each pair (`None`: no intrinsics given).
    pub pose: Option<PoseConfig>,
}

impl LoopConfig {
    /// The defaults for a `width` x `height` frame: re-key below a quarter of the coarse cells,
    /// refinement on with its budget of 400 matches per pair ([`RefineParams::ON_TARGET`]),
    /// 100 ms frame timeout, keyframe dropped after 3 faults in a row, the weighted homography
    /// fit on ([`HomographyConfig::new`]).
    pub fn new(width: usize, height: usize) -> Self {
        LoopConfig {
            width,
            height,
            min_matches: (width / 8) * (height / 8) / 4,
            refine: Some(RefineParams::ON_TARGET),
            frame_timeout_us: 100_000,
            rekey_after_faults: 3,
            homography: Some(HomographyConfig::new(width, height)),
            pose: None,
        }
    }
}

/// What the loop did, for the closing log lines.
#[derive(Clone, Copy, Debug, Default)]
pub struct Summary {
    /// Frames matched to a keyframe.
    pub pairs: u32,
    /// Keyframes set after the first.
    pub rekeys: u32,
    /// Capture faults by class ([`Fault::index`]).
    pub faults: [u32; Fault::ALL.len()],
    /// Keyframes dropped after faults in a row.
    pub keys_dropped: u32,
    /// Captures that ended with a frame or a fault (the one that met the end of the stream
    /// not counted).
    pub captures: u32,
    /// The pairs' cost, summed ([`Clock::UNIT`]).
    pub total_pair_counts: u64,
}

impl Summary {
    /// Mean cost of one pair.
    pub fn per_pair(&self) -> u64 {
        self.total_pair_counts / u64::from(self.pairs.max(1))
    }

    /// Logs the `done:` and `faults:` lines; `injected` is the count of injected faults (0
    /// without a fault plan).
    pub fn log<K: Clock>(&self, _clock: &K, injected: u32) {
        let n_faults: u32 = self.faults.iter().sum();
        defmt::info!(
            "done: {=u32} pairs, {=u32} re-keys, {=u32} faults in {=u32} captures, {=u64} {=str} per pair on average ({=f32} ms at 480 MHz, CPI 1 assumed)",
            self.pairs,
            self.rekeys,
            n_faults,
            self.captures,
            self.per_pair(),
            K::UNIT,
            est_ms(self.per_pair())
        );
        defmt::info!(
            "faults: total={=u32} timeout={=u32} short={=u32} torn={=u32} dma={=u32} abort={=u32} injected={=u32} keys_dropped={=u32}",
            n_faults,
            self.faults[Fault::Timeout.index()],
            self.faults[Fault::ShortFrame.index()],
            self.faults[Fault::TornFrame.index()],
            self.faults[Fault::DmaError.index()],
            self.faults[Fault::Aborted.index()],
            injected,
            self.keys_dropped
        );
    }
}

/// Why the loop stopped before the end of the stream (logged before it returns).
#[derive(Clone, Copy, Debug, PartialEq, Eq, defmt::Format)]
pub enum Stop {
    /// The embedded blob is not a model, or not an int8 one.
    Model,
    /// The matcher refused the model, the frame size or the arena.
    Matcher,
    /// The very first capture met the end of the stream.
    NoFrame,
    /// A capture error that no later capture mends ([`Outcome::Fatal`]).
    CaptureFailed,
    /// A frame could not go back into the rotation.
    Release,
}

/// Parses the embedded blob and checks that it is int8 (the only path the firmware links);
/// logs what is wrong.
pub fn int8_model(blob: &[u8]) -> Result<Model<'_>, Stop> {
    let model = Model::from_bytes(blob).map_err(|e| {
        defmt::error!("cannot parse the embedded model: {}", e);
        Stop::Model
    })?;
    match Precision::of(&model) {
        Ok(Precision::I8) => Ok(model),
        Ok(p) => {
            defmt::error!("the embedded model is not int8: {}", p);
            Err(Stop::Model)
        }
        Err(e) => {
            defmt::error!("cannot read the model's precision: {}", e);
            Err(Stop::Model)
        }
    }
}

/// Logs the image's start line: the blob (size, FNV-1a hash, which the host tests compare with
/// their file), the frame size, the arena and the loop's settings.
pub fn log_start(blob: &[u8], arena_bytes: usize, cfg: &LoopConfig) {
    defmt::info!(
        "matcher: model {=usize} B fnv={=u32:#010x} int8, frame {=usize}x{=usize}, arena {=usize} B, min_matches={=usize}, refine={=bool} refine_max={=u32}, homography={=bool}, pose={=bool}",
        blob.len(),
        fnv1a(blob),
        cfg.width,
        cfg.height,
        arena_bytes,
        cfg.min_matches,
        cfg.refine.is_some(),
        cfg.refine.map_or(0, |r| r.max_matches),
        cfg.homography.is_some(),
        cfg.pose.is_some()
    );
}

/// Builds the matcher for `width` x `height` frames in `slot` (in place, and out of line: its
/// construction's temporaries stay out of the caller's frame); logs a refusal.
#[inline(never)]
pub fn new_matcher<'s, 'm, 'a>(
    model: &Model<'m>,
    arena: &'a mut [u8],
    slot: &'s mut Option<QuantMatcher<'m, 'a>>,
    width: usize,
    height: usize,
) -> Result<&'s mut QuantMatcher<'m, 'a>, Stop> {
    QuantMatcher::new_in(slot, model, arena, width, height).map_err(|e| {
        defmt::error!("cannot build the int8 matcher: {}", e);
        Stop::Matcher
    })
}

/// Runs the match loop until the stream ends (`Ok`) or a state the loop cannot go on from
/// (`Err`, logged). `classify` sorts the camera's capture errors.
#[allow(clippy::too_many_arguments)]
pub fn run<C, const N: usize, K, S>(
    qm: &mut QuantMatcher<'_, '_>,
    capture: &mut Capture<C, N>,
    delay: &mut impl DelayNs,
    clock: &K,
    sink: &mut S,
    cfg: &LoopConfig,
    classify: fn(&dma::Error<C::Error>) -> Outcome,
) -> Result<Summary, Stop>
where
    C: CameraDma,
    C::Error: defmt::Format,
    K: Clock,
    S: ResultSink,
{
    let mut key_seq: Option<u32> = None;
    // Why the next good frame becomes the keyframe while there is none.
    let mut key_why = "first frame";
    let mut keyed = false;
    let mut s = Summary::default();
    let mut in_a_row = 0u32;
    loop {
        let got = capture.next_frame(delay, cfg.frame_timeout_us);
        // The capture this call ended, counted from 0 with the dropped frames.
        let index = capture.captures().wrapping_sub(1);
        let frame = match got {
            Ok(f) => f,
            Err(e) => match classify(&e) {
                Outcome::EndOfStream if index > 0 => break,
                Outcome::EndOfStream => {
                    defmt::error!("no frame in the stream: {}", e);
                    return Err(Stop::NoFrame);
                }
                Outcome::Fault(kind) => {
                    s.faults[kind.index()] += 1;
                    in_a_row += 1;
                    defmt::warn!(
                        "fault: frame={=u32} kind={=str} in_a_row={=u32}: {}; frame dropped",
                        index,
                        kind.name(),
                        in_a_row,
                        e
                    );
                    if in_a_row == cfg.rekey_after_faults && key_seq.take().is_some() {
                        key_why = "faults in a row";
                        s.keys_dropped += 1;
                        defmt::warn!(
                            "keyframe: dropped after {=u32} faults in a row; the next good frame is the keyframe",
                            in_a_row
                        );
                    }
                    continue;
                }
                Outcome::Fatal => {
                    defmt::error!("capture failed: {}", e);
                    return Err(Stop::CaptureFailed);
                }
            },
        };
        in_a_row = 0;
        let image = Frame::new(frame.pixels(), cfg.width, cfg.height);
        let new_key = match key_seq {
            None => Some(key_why),
            Some(key) => match match_frame(qm, &image, key, index, clock, sink, cfg) {
                Some((n, total)) => {
                    s.total_pair_counts += total;
                    s.pairs += 1;
                    (n < cfg.min_matches).then_some("match count below threshold")
                }
                None => Some("the match failed"),
            },
        };
        if let Some(why) = new_key {
            if set_keyframe(qm, &image, index, why, clock) {
                s.rekeys += u32::from(keyed);
                keyed = true;
                key_seq = Some(index);
            } else {
                key_seq = None;
                key_why = "the last keyframe could not be set";
            }
        }
        if let Err(e) = capture.release(frame) {
            defmt::error!("cannot release a frame: {}", e);
            return Err(Stop::Release);
        }
    }
    s.captures = capture.captures().wrapping_sub(1); // the last one met the end of the stream
    Ok(s)
}

/// Matches `image` (frame `seq`) to keyframe `key` (refined with `cfg.refine`, or the
/// network's own matches), logs the pair, hands the matches to `sink`; returns the match count
/// and the cost of the match, or `None` (logged) if the matcher refused the frame.
#[inline(never)]
fn match_frame<K: Clock, S: ResultSink>(
    qm: &mut QuantMatcher<'_, '_>,
    image: &Frame<'_>,
    key: u32,
    seq: u32,
    clock: &K,
    sink: &mut S,
    cfg: &LoopConfig,
) -> Option<(usize, u64)> {
    let mut timer = StageTimer::new(clock);
    let got = match &cfg.refine {
        Some(params) => qm.match_to_keyframe_refined_in_arena(image, params, &mut timer),
        None => qm
            .match_to_keyframe_in_arena(image, &mut timer)
            .map(|m| (m, RefineStats::default())),
    };
    let (matches, rs) = match got {
        Ok(m) => m,
        Err(e) => {
            defmt::warn!(
                "match: frame={=u32} key={=u32} failed: {}; re-key",
                seq,
                key,
                e
            );
            return None;
        }
    };
    let total = timer.log(seq, "match");
    if cfg.refine.is_some() {
        defmt::info!(
            "refine frame={=u32}: refined={=usize} flat={=usize} border={=usize} diverged={=usize} skipped={=usize}",
            seq,
            rs.refined,
            rs.flat,
            rs.outside,
            rs.diverged,
            rs.skipped
        );
    }
    let t_med = clock.now();
    let (med_a, med_e) = medians(matches);
    let med = clock.counts(clock.now() - t_med);
    defmt::info!(
        "pair key={=u32} frame={=u32}: matches={=usize} median_ua={=f32} median_ue={=f32} {=str}={=u64} est_ms_480MHz={=f32} (medians: {=u64} {=str})",
        key,
        seq,
        matches.len(),
        med_a,
        med_e,
        K::UNIT,
        total,
        est_ms(total),
        med,
        K::UNIT
    );
    let fit = cfg.homography.map(|hc| {
        let t0 = clock.now();
        let fit = hc.fit(matches);
        let cost = clock.counts(clock.now() - t0);
        log_homography(seq, key, matches.len(), &fit, cost, K::UNIT);
        fit
    });
    let pose_fit = cfg.pose.map(|pc| {
        let t0 = clock.now();
        let fit = pc.fit(matches);
        let cost = clock.counts(clock.now() - t0);
        log_pose(seq, key, matches.len(), &fit, cost, K::UNIT);
        fit
    });
    let geometry = Geometry {
        homography: fit,
        pose: pose_fit,
    };
    sink.write(key, seq, matches, &geometry);
    Some((matches.len(), total))
}

/// Logs a pair's relative pose and its cost.
fn log_pose(
    seq: u32,
    key: u32,
    n: usize,
    fit: &Result<Pose<f32>, sure_geometry::Error>,
    cost: u64,
    unit: &str,
) {
    match fit {
        Ok(p) => {
            let (r, t) = (p.r, p.t);
            defmt::info!(
                "pose frame={=u32} key={=u32}: inliers={=usize} of {=usize} in_front={=usize} iterations={=usize} {=str}={=u64} R=[{=f32} {=f32} {=f32}; {=f32} {=f32} {=f32}; {=f32} {=f32} {=f32}] t=[{=f32} {=f32} {=f32}]",
                seq,
                key,
                p.n_inliers,
                n,
                p.n_in_front,
                p.iterations,
                unit,
                cost,
                r[0][0],
                r[0][1],
                r[0][2],
                r[1][0],
                r[1][1],
                r[1][2],
                r[2][0],
                r[2][1],
                r[2][2],
                t[0],
                t[1],
                t[2]
            );
        }
        Err(e) => defmt::warn!(
            "pose frame={=u32} key={=u32}: no pose from {=usize} matches: {}; {=str}={=u64}",
            seq,
            key,
            n,
            e,
            unit,
            cost
        ),
    }
}

/// Logs a pair's homography fit and its cost.
fn log_homography(
    seq: u32,
    key: u32,
    n: usize,
    fit: &Result<Ransac<f32>, sure_geometry::Error>,
    cost: u64,
    unit: &str,
) {
    match fit {
        Ok(r) => {
            let h = r.h;
            defmt::info!(
                "homography frame={=u32} key={=u32}: inliers={=usize} of {=usize} iterations={=usize} {=str}={=u64} h=[{=f32} {=f32} {=f32}; {=f32} {=f32} {=f32}; {=f32} {=f32} {=f32}]",
                seq,
                key,
                r.n_inliers,
                n,
                r.iterations,
                unit,
                cost,
                h[0][0],
                h[0][1],
                h[0][2],
                h[1][0],
                h[1][1],
                h[1][2],
                h[2][0],
                h[2][1],
                h[2][2]
            );
        }
        Err(e) => defmt::warn!(
            "homography frame={=u32} key={=u32}: no fit from {=usize} matches: {}; {=str}={=u64}",
            seq,
            key,
            n,
            e,
            unit,
            cost
        ),
    }
}

/// Makes `image` the keyframe and logs its cost; `false` (logged) if the matcher refused it,
/// which leaves no keyframe.
#[inline(never)]
fn set_keyframe<K: Clock>(
    qm: &mut QuantMatcher<'_, '_>,
    image: &Frame<'_>,
    seq: u32,
    why: &str,
    clock: &K,
) -> bool {
    let mut timer = StageTimer::new(clock);
    if let Err(e) = qm.set_keyframe_traced(image, &mut timer) {
        defmt::warn!(
            "keyframe: frame={=u32} ({=str}) could not be set: {}; the next good frame is the keyframe",
            seq,
            why,
            e
        );
        return false;
    }
    let total = timer.log(seq, "keyframe");
    defmt::info!(
        "keyframe: frame={=u32} ({=str}) {=str}={=u64} est_ms_480MHz={=f32}",
        seq,
        why,
        K::UNIT,
        total,
        est_ms(total)
    );
    true
}

/// Records the clock reading at each stage boundary.
struct StageTimer<'c, K: Clock> {
    clock: &'c K,
    events: [(Stage, u64); Stage::COUNT + 2],
    n: usize,
    begin: u64,
}

impl<'c, K: Clock> StageTimer<'c, K> {
    fn new(clock: &'c K) -> Self {
        StageTimer {
            clock,
            events: [(Stage::Done, 0); Stage::COUNT + 2],
            n: 0,
            begin: clock.now(),
        }
    }

    /// Logs one line per stage and returns the cost of the whole call.
    fn log(&self, seq: u32, what: &str) -> u64 {
        let end = self.events[..self.n].last().map_or(self.begin, |&(_, t)| t);
        for w in self.events[..self.n].windows(2) {
            let ((stage, t0), (_, t1)) = (w[0], w[1]);
            defmt::info!(
                "stage {=str} frame={=u32} {=str}: {=str}={=u64}",
                what,
                seq,
                stage.name(),
                K::UNIT,
                self.clock.counts(t1 - t0)
            );
        }
        self.clock.counts(end - self.begin)
    }
}

impl<K: Clock> Trace for StageTimer<'_, K> {
    fn stage(&mut self, stage: Stage) {
        if let Some(e) = self.events.get_mut(self.n) {
            *e = (stage, self.clock.now());
            self.n += 1;
        }
    }
}

/// Milliseconds at [`TARGET_HZ`] if one count took one cycle (under QEMU, CPI 1: an
/// assumption; the M7 is dual-issue but stalls on memory, so the real figure may be either
/// side; on the board the counts are cycles and the figure is the time).
pub fn est_ms(counts: u64) -> f32 {
    (counts as f64 * 1000.0 / TARGET_HZ as f64) as f32
}

/// Lower medians (element `(n - 1) / 2` in ascending order) of u_a and u_e; NaN when empty.
fn medians(m: &[Match]) -> (f32, f32) {
    (
        lower_median(m, |x| x.aleatoric),
        lower_median(m, |x| x.epistemic),
    )
}

/// The lower median of `f` over `m` without scratch memory: the value of rank
/// `k = (n - 1) / 2` in `f32::total_cmp`'s order (`sure_core::kernels::quantile::rank`: 32
/// counting passes over `m`, about 0.3 M instructions for 852 matches where the pairwise
/// ranks, O(n^2), took 11.8 M).
fn lower_median(m: &[Match], f: fn(&Match) -> f32) -> f32 {
    let k = m.len().saturating_sub(1) / 2;
    key_of_rank(|| m.iter().map(|x| total_key(f(x))), k).map_or(f32::NAN, from_total_key)
}

/// FNV-1a, to name the embedded blob in the log (the host test compares it with its file).
fn fnv1a(bytes: &[u8]) -> u32 {
    bytes.iter().fold(0x811c_9dc5u32, |h, &b| {
        (h ^ u32::from(b)).wrapping_mul(0x0100_0193)
    })
}
