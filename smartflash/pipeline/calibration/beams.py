"""Each LED's beam (axis, cos^mu falloff) and gain from a matte white card lit by each LED.

A Lambertian patch at X on the card plane (known from the board's pose in the ambient frame)
lit by LED i, at the calibrated position P_i, reads

    I_i(X) = V(X) rho(X) g_i cos^mu_i(angle between a_i and X - P_i) cos(incidence) / r_i^2

(inverse-square and Lambert's cosine law; a_i the LED's axis, mu_i its exponent, g_i its gain;
Queau et al. 2018, "LED-based photometric stereo: modeling, calibration and numerical
solution", JMIV). V(X), the lens's vignetting (cos^4 and the lens's own falloff), and rho(X),
the paper's or card's albedo, are the same for every LED at a pixel: a fit of one LED alone
would mistake them for a centred beam. The fit therefore uses only ratios between LEDs: per
pixel the logarithm minus its (weighted) mean over the LEDs, which removes V and rho exactly
and leaves the differences between the beams. Because the LEDs sit at different places on
the ring, the same card point lies at different angles from each of them, which fixes every
LED's axis (2 angles), mu and gain up to one common factor per pixel. The gains are returned
with mean 1.

What the ratios fix well are the differences between the LEDs. The ring's common beam (the
mean tilt of all axes, the mean mu) is the fit's weakest direction: the card lies near where
the beams cross, so every LED sees a card point at nearly the same angle off its axis, and a
common change scales all LEDs at a point alike, as vignetting does; only the parallax between
the LEDs and the scatter of their aim separate it (`common_modes` reports it). It is also the
direction a near-light solve at the card's distance is least sensitive to, for the same
reason. Errors of the LED positions go into it too (on the twin, the mirror calibration's
0.8 mm toward the camera adds about 2 % to every mu).

Each sample is a block of pixels averaged (every pixel's light counts: at 18 MP a block is
about 17 x 17 pixels), and the fit weighs each LED's log signal by its inverse shot-noise
variance (EMVA 1288), so the dim edge of the field, where the beams differ most, does not
bring its noise in unweighted.

The fit is judged by its residual, the RMS of the log-ratio misfit (about the relative error
of the model), and by the parameters' standard deviations from the residual and the Jacobian.
A card that covers too little of the field, a beam the card cannot pin down, or a beam whose
shape the cos^mu model does not describe (residual structure above `FLAT_FIELD_RESIDUAL`) is
handled as DESIGN.md asks: a CalibrationError naming the file or LED and what to do, or, for
the last case, a smooth per-LED flat field over emission angles (`BeamFit.flat_field`) that the
near-light solver applies on top of the model (docs/beams.md).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from smartflash.core.errors import CancelFlag, PipelineError, check_cancel
from smartflash.core.imagefiles import RAW_SUFFIXES
from smartflash.core.rigfile import Rig
from smartflash.pipeline.calibration.board import BoardSpec, board_image
from smartflash.pipeline.calibration.detect import BoardDetector
from smartflash.pipeline.calibration.errors import CalibrationError
from smartflash.pipeline.calibration.geometry import board_pose, pixel_rays
from smartflash.pipeline.calibration.images import find_frame, read_grey8, read_linear
from smartflash.pipeline.calibration.intrinsics import Intrinsics
from smartflash.pipeline.photometry.load import DecodeOptions, decode_image
from smartflash.pipeline.photometry.raw import as_shot_white_balance

WHITE_MARGIN_MM = 0.8
SATURATED = 0.98
MIN_SIGNAL = 0.02            # LED minus ambient, fraction of full scale, at every LED
SAMPLES = 60_000             # card points sampled from the frame
FIT_SAMPLES = 20_000         # of those, the ones the fit uses
GRID = (8, 6)                # field cells for the coverage check
MIN_COVERAGE = 0.6           # fraction of the field cells the usable card must reach
MAX_MU_SIGMA = 0.05          # relative standard deviation of mu the card must reach
MAX_AXIS_SIGMA_DEG = 0.5     # axes are wanted within 1 deg: two standard deviations
FLAT_FIELD_RESIDUAL = 0.01   # smooth misfit (RMS of log) above which a flat field is stored
FLAT_FIELD_CELLS = 9
FLAT_FIELD_ITERATIONS = 4


@dataclass
class BeamFit:
    """Per LED: unit axes (N, 3) in the camera frame, the axes' offsets from their nominal
    aim (N, 2: toward image right and image down, degrees), mu (N,), gains (N,, mean 1), the
    standard deviations of those, the fit residual (N,; RMS of the log-ratio misfit) and,
    where the model's residual called for it, a flat field per LED."""

    axes: np.ndarray
    aim_offset_deg: np.ndarray
    mu: np.ndarray
    gains: np.ndarray
    axis_sigma_deg: np.ndarray
    mu_sigma: np.ndarray
    gain_sigma: np.ndarray
    residual: np.ndarray
    smooth_residual: np.ndarray
    coverage: float
    points: int
    flat_field: list[dict[str, Any]] | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def count(self) -> int:
        return len(self.mu)

    def led_record(self, led: int) -> dict[str, Any]:
        """What the calibration file keeps about LED `led`'s beam (besides axis, mu, gain)."""
        out: dict[str, Any] = {
            "aim_offset_deg": [round(float(v), 4) for v in self.aim_offset_deg[led]],
            "axis_sigma_deg": float(self.axis_sigma_deg[led]),
            "mu_sigma": float(self.mu_sigma[led]), "gain_sigma": float(self.gain_sigma[led]),
            "beam_residual": float(self.residual[led]),
            "beam_smooth_residual": float(self.smooth_residual[led])}
        if self.flat_field is not None:
            out["flat_field"] = self.flat_field[led]
        return out

    def apply(self, rig: Rig, source: str = "") -> None:
        """Write the fitted beams and gains into `rig` (a calibration with positions)."""
        if len(rig.leds) != self.count:
            raise CalibrationError(f"{source}: {self.count} beams for {len(rig.leds)} LEDs")
        for k, led in enumerate(rig.leds):
            led.gain, led.axis, led.mu = float(self.gains[k]), self.axes[k].copy(), float(
                self.mu[k])
            led.extra.update(self.led_record(k))
        rig.extra["gains_measured"] = True
        rig.extra["beams"] = {**self.summary(), "session": source}
        rig.extra.pop("emission", None)

    def summary(self) -> dict[str, Any]:
        """The fit as a whole, for the calibration file's `beams` record."""
        return {"model": "cos^mu about a fitted axis, from ratios between LEDs",
                "card_coverage": self.coverage, "points": self.points,
                "max_residual": float(self.residual.max()),
                "flat_field": self.flat_field is not None, **self.extra}


def _white_paper(board: BoardSpec, points_board: np.ndarray, margin_mm: float) -> np.ndarray:
    """True for board-frame points on white paper or the white card over the window, at
    least `margin_mm` from ink and inside the board."""
    ppm = 8.0
    white = (board_image(board, ppm) > 127).astype(np.uint8)
    x0, y0, x1, y1 = (int(round(v * ppm)) for v in board.window_mm)
    white[y0:y1, x0:x1] = 1                         # the white card over the mirror
    k = 2 * int(np.ceil(margin_mm * ppm)) + 1
    white = cv2.erode(white, np.ones((k, k), np.uint8), borderValue=0)
    col = np.floor(points_board[:, 0] * ppm).astype(int)
    row = np.floor(points_board[:, 1] * ppm).astype(int)
    inside = (col >= 0) & (row >= 0) & (col < white.shape[1]) & (row < white.shape[0])
    out = np.zeros(len(points_board), bool)
    out[inside] = white[row[inside], col[inside]] > 0
    return out


def nominal_axes(positions_mm: np.ndarray, aim_mm: Sequence[float]) -> np.ndarray:
    """Unit axes (N, 3) of LEDs at `positions_mm` aimed at the point `aim_mm`."""
    axes = np.asarray(aim_mm, float) - np.asarray(positions_mm, float)
    return axes / np.linalg.norm(axes, axis=1, keepdims=True)


def assume_nominal_beams(rig: Rig, aim_mm: Sequence[float], mu: float) -> None:
    """Without a white-card frame: every LED aimed at `aim_mm` with the datasheet's `mu`
    (what the ring was built to), recorded as assumed so nobody mistakes it for a fit."""
    for led, axis in zip(rig.leds, nominal_axes(rig.positions_mm, aim_mm), strict=True):
        led.axis, led.mu = axis, float(mu)
    rig.extra["emission"] = {"assumed": True, "aim_mm": [float(v) for v in aim_mm],
                             "mu": float(mu)}


def tangent_basis(axes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per axis two unit vectors across it: e1 toward the camera's +x (image right), e2 =
    axis x e1 (toward image down for an axis along +z)."""
    e1 = np.array([1.0, 0.0, 0.0]) - axes[:, :1] * axes
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, np.cross(axes, e1)


@dataclass
class _Card:
    """The usable card points: camera-frame points (M, 3), the card's normal, the frames'
    log signal (N, M) above ambient and its weights (`log_weights`), and the source names
    for messages."""

    points: np.ndarray
    normal: np.ndarray
    log_signal: np.ndarray
    weights: np.ndarray
    coverage: float
    ambient_path: Path


def _block_means(image: np.ndarray, step: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean and maximum of `image` over step x step blocks (the whole blocks that fit)."""
    h, w = (image.shape[0] // step) * step, (image.shape[1] // step) * step
    blocks = image[:h, :w].reshape(h // step, step, w // step, step)
    return blocks.mean(axis=(1, 3), dtype=np.float64).ravel(), blocks.max(axis=(1, 3)).ravel()


def _raw_of(path: Path) -> Path | None:
    """The RAW file beside a JPEG of the same stem (RAW+JPEG capture), if any."""
    hits = [p for p in path.parent.iterdir()
            if p.stem == path.stem and p.suffix.lower() in RAW_SUFFIXES and p.is_file()]
    return hits[0] if len(hits) == 1 else None


def _raw_white_balance(ambient_path: Path) -> tuple[float, float, float] | None:
    """One white balance for all the card's RAW frames (the ambient frame's as-shot one),
    None when the card has no RAW frames."""
    raw = _raw_of(ambient_path)
    return None if raw is None else as_shot_white_balance(raw)


def _card_frame(path: Path, lut: np.ndarray | None,
                raw_wb: tuple[float, float, float] | None) -> np.ndarray:
    """A card frame's linear grey in [0, 1]: from its RAW where the capture kept one (as
    DESIGN.md's rule for frames in two files: the RAW is linear by construction, no response
    curve enters the beams), clipped photosites at 1 so the block test sees them; else the
    8-bit frame through `lut`."""
    raw = _raw_of(path) if raw_wb is not None else None
    if raw is None:
        return read_linear(path, lut)
    try:
        decoded = decode_image(raw, 1, DecodeOptions(white_balance=raw_wb))
    except PipelineError as err:
        raise CalibrationError(str(err)) from None
    grey = decoded.grey.astype(np.float32) / np.float32(65535.0)
    if decoded.saturated is not None:
        grey[decoded.saturated > 0] = 1.0
    return grey


def _read_card(folder: Path, count: int, intrinsics: Intrinsics, board: BoardSpec,
               cancel: CancelFlag | None, lut: np.ndarray | None = None) -> _Card:
    """The card's samples: each the mean over a block of step x step pixels (about SAMPLES
    blocks over the frame), so that every pixel's light counts and the samples' noise falls
    with the block's size (a point sample would throw that light away); a block is kept
    where all of it lies on white paper or card and none of it clipped."""
    K, dist = np.asarray(intrinsics.K, float), np.asarray(intrinsics.dist, float)
    ambient_path = find_frame(folder, "ambient")
    pose = board_pose(BoardDetector(board).detect(read_grey8(ambient_path)), K, dist,
                      str(ambient_path))
    raw_wb = _raw_white_balance(ambient_path)
    ambient = _card_frame(ambient_path, lut, raw_wb)
    h, w = ambient.shape
    step = max(1, int(np.sqrt(h * w / SAMPLES)))
    v, u = np.mgrid[0:h // step, 0:w // step] * step + (step - 1) / 2.0
    pixels = np.stack([u.ravel(), v.ravel()], axis=1)
    rays = pixel_rays(pixels, K, dist)
    n = pose.normal
    points = rays * ((pose.tvec @ n) / (rays @ n))[:, None]
    # the block reaches half its diagonal from its centre, at the card's scale
    mm_per_px = float(np.median(points[:, 2])) / float(K[0, 0])
    usable = _white_paper(board, (points - pose.tvec) @ pose.R,
                          WHITE_MARGIN_MM + 0.71 * step * mm_per_px)
    base = _block_means(ambient, step)[0]
    signal = np.empty((count, len(pixels)), np.float64)
    for led in range(count):
        check_cancel(cancel, "beam calibration")
        path = find_frame(folder, str(led))
        frame = _card_frame(path, lut, raw_wb)
        if frame.shape != ambient.shape:
            raise CalibrationError(f"{path}: size differs from the ambient frame's")
        value, peak = _block_means(frame, step)
        white = usable & (peak < SATURATED)
        if white.sum() and np.mean(peak[usable] >= SATURATED) > 0.5:
            raise CalibrationError(f"{path}: the white card is saturated; lower the exposure")
        if not np.any(value[usable] - base[usable] > MIN_SIGNAL):
            raise CalibrationError(f"LED {led}: {path} is not brighter than the ambient frame")
        usable = white & (value - base > MIN_SIGNAL)
        signal[led] = value - base
    cells = np.zeros(GRID, bool)
    gx = np.minimum((pixels[usable, 0] * GRID[0] // w).astype(int), GRID[0] - 1)
    gy = np.minimum((pixels[usable, 1] * GRID[1] // h).astype(int), GRID[1] - 1)
    cells[gx, gy] = True
    coverage = float(cells.mean())
    if coverage < MIN_COVERAGE:
        raise CalibrationError(
            f"{ambient_path}: the white card, lit by every LED, reaches only {coverage:.0%} of "
            f"the field (need {MIN_COVERAGE:.0%}); lay the board flat facing the camera at "
            "about the working distance so that it fills the frame, with the white card over "
            "the mirror, and keep every LED's light on it")
    signal = signal[:, usable]
    return _Card(points[usable], n, np.log(signal), log_weights(signal, base[usable]), coverage,
                 ambient_path)


class _Model:
    """Log of the beam-and-geometry factor of each LED at the card points. Parameters, per
    LED (rows of an (N, 4) array): two tangent offsets of the axis from its nominal aim, mu
    and the log gain."""

    def __init__(self, positions: np.ndarray, points: np.ndarray, normal: np.ndarray,
                 axes0: np.ndarray) -> None:
        self.axes0 = axes0
        self.e1, self.e2 = tangent_basis(axes0)
        to_point = points[None] - positions[:, None]                  # (N, M, 3)
        r = np.linalg.norm(to_point, axis=2)
        self.dirs = to_point / r[..., None]
        incidence = np.abs(self.dirs @ normal)
        self.log_geometry = np.log(np.maximum(incidence, 1e-6)) - 2.0 * np.log(r)

    def _unnormalised(self, p: np.ndarray) -> np.ndarray:
        return self.axes0 + p[:, :1] * self.e1 + p[:, 1:2] * self.e2

    def axes(self, p: np.ndarray) -> np.ndarray:
        a = self._unnormalised(p)
        return a / np.linalg.norm(a, axis=1, keepdims=True)

    def _cos(self, p: np.ndarray) -> np.ndarray:
        return np.clip(np.einsum("kmi,ki->km", self.dirs, self.axes(p)), 1e-6, None)

    def log_value(self, p: np.ndarray) -> np.ndarray:
        return p[:, 3:] + p[:, 2:3] * np.log(self._cos(p)) + self.log_geometry

    def jacobian(self, p: np.ndarray) -> np.ndarray:
        """(N, M, 4) derivatives of LED k's log value at each point by its own parameters;
        the other LEDs' parameters do not enter it."""
        b = self._unnormalised(p)
        norm = np.linalg.norm(b, axis=1, keepdims=True)
        a = b / norm
        c = self._cos(p)
        out = np.empty(c.shape + (4,))
        for j, e in enumerate((self.e1, self.e2)):
            da = (e - a * np.sum(a * e, axis=1, keepdims=True)) / norm      # (N, 3)
            out[..., j] = p[:, 2:3] * np.einsum("kmi,ki->km", self.dirs, da) / c
        out[..., 2] = np.log(c)
        out[..., 3] = 1.0
        return out


def _centred(x: np.ndarray) -> np.ndarray:
    return x - x.mean(axis=0, keepdims=True)


class _RatioFit:
    """The weighted least-squares problem of the log-ratios. Per card point the LEDs' log
    signals carry one unknown common term (vignetting, albedo), removed by centring with the
    weights w_k: r_k = e_k - sum_j w_j e_j / W (e = model - data, W = sum_j w_j), residuals
    sqrt(w_k) r_k, plus one row pinning the sum of the log gains to 0. The weights are the
    inverse variances of the log signals (`log_weights`). Its normal equations come straight
    from the per-LED Jacobians A_k: J^T J = sum over points of A_j^T (w_j delta_jl -
    w_j w_l / W) A_l and J^T r = sum A_j^T w_j r_j."""

    def __init__(self, model: _Model, log_signal: np.ndarray, weights: np.ndarray) -> None:
        self.model, self.data, self.n = model, log_signal, len(log_signal)
        self.w = weights
        self.sqrt_w = np.sqrt(weights)
        self.share = weights / weights.sum(axis=0, keepdims=True)

    def residuals(self, p: np.ndarray) -> np.ndarray:
        e = self.model.log_value(p.reshape(self.n, 4)) - self.data
        r = (e - np.sum(self.share * e, axis=0, keepdims=True)) * self.sqrt_w
        return np.concatenate([r.ravel(), [p.reshape(self.n, 4)[:, 3].sum()]])

    def normal_equations(self, p: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = self.n
        own = self.model.jacobian(p.reshape(n, 4))                    # (N, M, 4)
        diagonal = np.einsum("km,kmi,kmj->kij", self.w, own, own)
        cross = (own * (self.w * np.sqrt(self.share / self.w))[..., None]).transpose(
            1, 0, 2).reshape(own.shape[1], 4 * n)                     # w_k / sqrt(W)
        jtj = -(cross.T @ cross)
        for k in range(n):
            jtj[4 * k:4 * k + 4, 4 * k:4 * k + 4] += diagonal[k]
        jtr = np.einsum("kmj,km->kj", own, r[:-1].reshape(n, -1) * self.sqrt_w).ravel()
        gauge = np.zeros(4 * n)
        gauge[3::4] = 1.0
        return jtj + np.outer(gauge, gauge), jtr + gauge * r[-1]


def log_weights(signal: np.ndarray, ambient: np.ndarray) -> np.ndarray:
    """Inverse variances of the log signals (N, M) for signals above an ambient (M,): shot
    noise (EMVA 1288) makes a frame's variance proportional to its level, so the LED frame's
    signal + ambient plus the subtracted ambient's: var(log s) ~ (s + 2 a) / s^2, up to the
    sensor's unknown conversion gain (a common factor the fit's scale absorbs). Unweighted,
    the dim samples at the field's edge, where the LEDs' beams differ most, would dominate
    the fit's error."""
    return signal ** 2 / (signal + 2.0 * np.maximum(ambient, 0.0))


def _smooth_misfit(card: _Card, misfit: np.ndarray) -> np.ndarray:
    """The RMS, per LED, of the misfit averaged in cells of the field: the part of the
    residual that is structure (a beam shape cos^mu does not describe), not pixel noise."""
    xy = card.points[:, :2] / card.points[:, 2:]
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    cell = np.floor((xy - lo) / (hi - lo + 1e-12) * 8).clip(0, 7).astype(int)
    index = cell[:, 0] * 8 + cell[:, 1]
    counts = np.bincount(index, minlength=64)
    full = counts >= 20
    out = np.empty(len(misfit))
    for led, row in enumerate(misfit):
        means = np.bincount(index, weights=row, minlength=64)[full] / counts[full]
        out[led] = float(np.sqrt(np.mean(means ** 2)))
    return out


def _direction_tables(positions: np.ndarray, axes: np.ndarray, card: _Card,
                      values: np.ndarray) -> list[dict[str, Any]]:
    """Per LED: `values` (N, M: log gains at the card points) binned on a grid of emission
    directions (FlatField's coordinates, `FLAT_FIELD_CELLS` a side over the range the card
    covers) and smoothed."""
    e1, e2 = tangent_basis(axes)
    out = []
    cells = FLAT_FIELD_CELLS
    for led in range(len(axes)):
        d = card.points - positions[led]
        along = d @ axes[led]
        tx, ty = (d @ e1[led]) / along, (d @ e2[led]) / along
        lo = np.array([tx.min(), ty.min()])
        hi = np.array([tx.max(), ty.max()])
        ix = np.clip(((tx - lo[0]) / (hi[0] - lo[0]) * (cells - 1)).round(), 0, cells - 1)
        iy = np.clip(((ty - lo[1]) / (hi[1] - lo[1]) * (cells - 1)).round(), 0, cells - 1)
        index = (iy * cells + ix).astype(int)
        counts = np.bincount(index, minlength=cells * cells).astype(float)
        sums = np.bincount(index, weights=values[led], minlength=cells * cells)
        grid = np.divide(sums, counts, out=np.zeros_like(sums), where=counts > 0)
        grid = grid.reshape(cells, cells).astype(np.float32)
        weight = (counts > 0).reshape(cells, cells).astype(np.float32)
        blur = cv2.GaussianBlur(grid, (3, 3), 0.8)
        norm = cv2.GaussianBlur(weight, (3, 3), 0.8)
        smooth = np.divide(blur, norm, out=np.zeros_like(blur), where=norm > 1e-3)
        out.append({"e1": e1[led].tolist(), "e2": e2[led].tolist(),
                    "tan_min": lo.tolist(), "tan_max": hi.tolist(),
                    "log_gain": np.round(smooth, 5).tolist()})
    return out


def _flat_field(positions: np.ndarray, axes: np.ndarray, card: _Card,
                misfit: np.ndarray) -> list[dict[str, Any]]:
    """Per LED f_i, a log gain over emission directions with misfit_i(x) = f_i(d_i(x)) -
    mean_j f_j(d_j(x)) at the card points x (d_i(x) the direction from LED i to x): the
    ratios only give f up to its mean over the LEDs at each card point, and that mean is
    not one function of direction (each LED sees a card point in its own direction), so it
    is restored by fixed-point iteration, f_i <- misfit_i + mean_j f_j(d_j). An object off
    the card's plane then gets each LED's own correction, not the card point's mean."""
    from smartflash.pipeline.photometry.flatfield import FlatField

    values = misfit
    for _ in range(FLAT_FIELD_ITERATIONS):
        tables = _direction_tables(positions, axes, card, values)
        at_card = np.array([np.log(FlatField.from_json(t, "flat field").factor(
            (card.points - positions[k]).T, axes[k])) for k, t in enumerate(tables)])
        values = misfit + at_card.mean(axis=0)
    return _direction_tables(positions, axes, card, values)


def levenberg_marquardt(problem: _RatioFit, p0: np.ndarray, lower: np.ndarray,
                        upper: np.ndarray, iterations: int = 60
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Minimise |residuals(p)|^2 within [lower, upper] (Levenberg 1944, Marquardt 1963, with
    Marquardt's diagonal scaling; steps clipped to the bounds), on the problem's normal
    equations. Returns the parameters, the residuals and J^T J there."""
    p = np.clip(np.asarray(p0, float), lower, upper)
    r = problem.residuals(p)
    jtj, jtr = problem.normal_equations(p, r)
    cost, damping = float(r @ r), 1e-3
    for _ in range(iterations):
        scale = np.maximum(np.diag(jtj), 1e-12)
        while True:
            step = np.linalg.solve(jtj + damping * np.diag(scale), -jtr)
            trial = np.clip(p + step, lower, upper)
            r_trial = problem.residuals(trial)
            trial_cost = float(r_trial @ r_trial)
            if trial_cost < cost:
                break
            damping *= 10.0
            if damping > 1e12:
                return p, r, jtj
        done = cost - trial_cost < 1e-10 * cost
        p, r, cost = trial, r_trial, trial_cost
        jtj, jtr = problem.normal_equations(p, r)
        damping = max(damping / 10.0, 1e-9)
        if done:
            break
    return p, r, jtj


def calibrate_beams(folder: str | os.PathLike[str], positions_mm: np.ndarray,
                    intrinsics: Intrinsics, board: BoardSpec, *,
                    aim_mm: Sequence[float] = (0.0, 0.0, 300.0),
                    mu_start: float = 3.5, cancel: CancelFlag | None = None,
                    lut: np.ndarray | None = None) -> BeamFit:
    """Fit every LED's axis, mu and gain from `folder` (ambient.* and one image per LED by
    index, the board lying flat with the white card over its window); 8-bit frames are
    linearised through `lut` (the camera's fitted response, response.py) where given, else
    the inverse sRGB curve.

    The axes start aimed at `aim_mm` (the nominal ring), mu at `mu_start` (the fitted LED's
    datasheet viewing angle). Raises CalibrationError naming the file or LED at fault; a set
    `cancel` raises Cancelled between frames and before the fit.
    """
    check_cancel(cancel, "beam calibration")
    folder = Path(folder)
    positions = np.asarray(positions_mm, float)
    n = len(positions)
    card = _read_card(folder, n, intrinsics, board, cancel, lut)
    check_cancel(cancel, "beam calibration")
    m = card.points.shape[0]
    pick = (np.random.default_rng(0).choice(m, FIT_SAMPLES, replace=False) if m > FIT_SAMPLES
            else np.arange(m))
    axes0 = nominal_axes(positions, aim_mm)
    model = _Model(positions, card.points[pick], card.normal, axes0)
    start = np.tile([0.0, 0.0, float(mu_start), 0.0], n)
    lower = np.tile([-0.5, -0.5, 0.05, -3.0], n)
    upper = np.tile([0.5, 0.5, 500.0, 3.0], n)
    flat_p, r, jtj = levenberg_marquardt(_RatioFit(model, card.log_signal[:, pick],
                                                   card.weights[:, pick]), start,
                                         lower, upper)
    p = flat_p.reshape(n, 4)
    # data over model, as a log ratio: what a flat field multiplies the model by
    misfit_all = (_centred(card.log_signal)
                  - _centred(_Model(positions, card.points, card.normal, axes0).log_value(p)))
    residual = np.sqrt(np.mean(misfit_all ** 2, axis=1))
    s2 = float(r[:-1] @ r[:-1]) / max(1, r.size - flat_p.size)
    covariance = np.linalg.pinv(jtj) * s2
    sd = np.sqrt(np.clip(np.diag(covariance), 0.0, None)).reshape(n, 4)
    axes, mu, gains = model.axes(p), p[:, 2], np.exp(p[:, 3])
    axis_sigma = np.degrees(np.hypot(sd[:, 0], sd[:, 1]))
    mu_sigma = sd[:, 2]
    for led in range(n):
        if mu_sigma[led] > MAX_MU_SIGMA * mu[led] or axis_sigma[led] > MAX_AXIS_SIGMA_DEG:
            raise CalibrationError(
                f"LED {led}: the white card does not pin down its beam (mu {mu[led]:.1f} +- "
                f"{mu_sigma[led]:.1f}, axis +- {axis_sigma[led]:.2f} deg) in "
                f"{card.ambient_path.parent}; lay the board so that it fills the frame and "
                "every LED lights most of it (a narrow LED needs the card farther away)")
        if np.any(np.abs(p[led, :2]) >= 0.499):
            raise CalibrationError(
                f"LED {led}: its fitted axis is more than 26 deg off the nominal aim in "
                f"{card.ambient_path.parent}; check that the LED sits in its seat and that "
                "the LED images are in ring order")
    tilt = np.degrees(np.arctan(p[:, :2]))
    smooth = _smooth_misfit(card, misfit_all)
    flat = (_flat_field(positions, axes, card, misfit_all)
            if smooth.max() > FLAT_FIELD_RESIDUAL else None)
    mean_gain = gains.mean()
    return BeamFit(axes=axes, aim_offset_deg=tilt, mu=mu, gains=gains / mean_gain,
                   axis_sigma_deg=axis_sigma, mu_sigma=mu_sigma,
                   gain_sigma=sd[:, 3] * gains / mean_gain, residual=residual,
                   smooth_residual=smooth, coverage=card.coverage, points=int(m),
                   flat_field=flat, extra={"aim_mm": [float(v) for v in aim_mm],
                                           "mu_start": float(mu_start),
                                           **common_modes(p, covariance)})


def common_modes(p: np.ndarray, covariance: np.ndarray) -> dict[str, Any]:
    """The ring's common beam: the mean aim offset of all LEDs (degrees, image right and
    down) and the relative standard deviations of it and of the mean mu, from the fit's
    parameters `p` (N, 4) and their covariance. These are the modes the card pins down
    worst: the card lies near where the beams cross, so every LED sees a card point at
    nearly the same angle off its axis, and a common tilt or a common change of mu scales
    all LEDs at a point alike, as vignetting does, which the ratios cancel. Only the
    parallax between the LEDs and the scatter of their aim separate them (docs/beams.md)."""
    n = len(p)
    picks = np.zeros((3, 4 * n))
    picks[0, 0::4] = picks[1, 1::4] = 1.0 / n
    picks[2, 2::4] = 1.0 / (n * p[:, 2])
    cov = picks @ covariance @ picks.T
    return {"common_aim_offset_deg": [round(float(v), 4)
                                      for v in np.degrees(np.arctan(p[:, :2].mean(axis=0)))],
            "common_aim_sigma_deg": float(np.degrees(np.sqrt(max(cov[0, 0] + cov[1, 1], 0.0)))),
            "mean_mu_sigma": float(np.sqrt(max(cov[2, 2], 0.0)))}
