"""One transmitter -> one receiver: a channel realisation, and its two fidelities.

``Link(profile, tx_pose, rng)`` *generates* the realisation: the transmit-level draw, the
shadowing field, the fading scatterers, the dropout process, the carrier offset and the noise
stream, each from its own child of ``rng``. ``state`` evaluates the realisation at a receiver
pose; ``measure`` turns it into what the sounder would report (measurement fidelity) and
``apply_iq`` applies it to a block of complex64 samples (IQ fidelity). Both read the same
realisation, so they agree (``tests/test_channel_fidelity.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from operator import attrgetter

import numpy as np

from sounder.config import SounderConfig

from . import _kernels
from . import _kernels_block as _kblock
from . import _kernels_scale as _kscale
from . import _kernels_state as _kstate
from .antenna import pattern_gain_db, pattern_table_columns
from .dropout import DropoutProcess
from .errors import ChannelError, ConfigError, InputError
from .estimator import REF_POWER_DB, decorrelated_bin_db, estimate, iq_noise_to_bin_db, snr_chip_db
from .fading import FAR_ORIGIN_S, RicianFading, check_cycles, start_cycles
from .geometry import Pose, PoseTrack, body_to_enu_matrix, ray_angles_in_body
from .profile import Profile, load_profile
from .propagation import (
    free_space_gain_db,
    fresnel_reflection,
    roughness_factor,
    two_ray_geometry,
    wavelength_m,
)
from .shadowing import ShadowField

__all__ = ["Link", "LinkState", "BOLTZMANN_DBM_HZ"]

BOLTZMANN_DBM_HZ = 10.0 * math.log10(1.380649e-23) + 30.0  # dBm per hertz per kelvin
GRID_STEP = 256  # samples between complex channel-gain points in apply_iq (fading resolution)
COARSE_STEP = 8192  # samples between large-scale evaluations in apply_iq's exact mode
GEOMETRY_STEP_S = 0.1  # pose time between large-scale evaluations in apply_iq's grid mode (1 m at 10 m/s)
DROPOUT_STEP = 8192  # samples between dropout-state evaluations in apply_iq (4 ms at 2 MS/s)
FADING_STEP = 1024  # samples between fading evaluations in apply_iq (>= 17 per cycle at 113 Hz)
JITTER_TABLE = 1 << 16  # noise-jitter values, one per sounder period (repeats after ~36 min)
# input samples a link with a sample-clock offset keeps: its delay accumulates up to CLOCK_RING - 2
# samples (32.8 ms at 2 MS/s; 18 h at 0.5 ppm, 27 min at 20 ppm) before it wraps, and a negative
# offset starts there (a latency of that much); 512 KiB of complex64 per link
CLOCK_RING = 1 << 16
FADING_POINTS = 16  # fading gains averaged per sounder period in measure (>= 4 per Doppler cycle at 10 m/s)
TRACK_BLOCK = 4096  # sounder periods of tracking draws generated at a time
_ST_LOS, _ST_FADING, _ST_TURN, _ST_COUNTER, _ST_ORIGIN = (_kblock.STATE.index(k) for k in (
    "los_cycles", "fading_cycles", "turn_t", "counter", "origin_s"))
_POSE_VALUES = attrgetter(*PoseTrack.FIELDS)
_NO_NODES = np.empty((0, 7))


@dataclass(frozen=True)
class LinkState:
    """The realisation evaluated at one receiver pose (all gains in dB).

    ``signal_db`` is the ``power_db`` the sounder would read without noise; ``noise_bin_db``
    its per-bin correlation noise; ``iq_gain_db`` the amplitude gain applied to the IQ and
    ``iq_noise_db`` the IQ noise variance per complex sample.
    """

    t_s: float
    distance_m: float
    elevation_deg: float
    azimuth_deg: float
    free_space_db: float
    antenna_tx_db: float
    antenna_rx_db: float
    ground_db: float
    airframe_db: float
    shadowing_db: float
    fading_db: float
    dropped: bool
    path_gain_db: float
    iq_gain_db: float
    iq_noise_db: float
    signal_db: float
    noise_bin_db: float
    snr_db: float
    doppler_hz: float
    max_doppler_hz: float

    def to_dict(self) -> dict:
        """Plain-Python dict."""
        return {k: (bool(v) if isinstance(v, (bool, np.bool_)) else float(v)) for k, v in self.__dict__.items()}


_COLUMNS = ("t_s",) + PoseTrack.FIELDS
_REQUIRED = ("t_s", "east_m", "north_m", "up_m")  # a dict's other columns default to a Pose's (0)


def _as_arrays(poses, where: str) -> dict[str, np.ndarray]:
    """Receiver poses (a Pose, a sequence of them, a PoseTrack or a dict of columns) as float64
    columns ``("t_s",) + PoseTrack.FIELDS`` of one length, every value finite.

    Raises
    ------
    InputError
        Naming the missing, unknown, misshapen or non-finite column (``where``: the caller), or
        the entry of a sequence that is not a Pose.
    """
    if isinstance(poses, Pose):
        poses = [poses]
    if isinstance(poses, PoseTrack):
        a = {"t_s": poses.t_s, **{f: getattr(poses, f) for f in PoseTrack.FIELDS}}
    elif isinstance(poses, dict):
        missing = [k for k in _REQUIRED if k not in poses]
        unknown = sorted(str(k) for k in poses if k not in _COLUMNS)
        if missing or unknown:
            raise InputError(f"{where}: pose columns: missing {missing}, unknown {unknown} (known: {list(_COLUMNS)})")
        a = {}
        for k in _COLUMNS:
            try:
                a[k] = np.atleast_1d(np.asarray(poses[k], dtype=np.float64)) if k in poses else None
            except (TypeError, ValueError) as exc:
                raise InputError(f"{where}: pose column {k}: not numbers ({exc})") from None
        shape = a["t_s"].shape
        for k in _COLUMNS:
            if a[k] is None:
                a[k] = np.zeros(shape)
            elif a[k].ndim != 1 or a[k].shape != shape:
                raise InputError(f"{where}: pose column {k} has shape {a[k].shape}, expected {shape} (as t_s)")
    else:
        try:
            poses = list(poses)
        except TypeError:
            raise InputError(f"{where}: expected Poses, a PoseTrack or a dict of columns, "
                             f"got {type(poses).__name__}") from None
        for i, p in enumerate(poses):
            if not isinstance(p, Pose):
                raise InputError(f"{where}: pose {i} must be a channel.Pose, got {type(p).__name__}")
        a = {f: np.array([getattr(p, f) for p in poses], dtype=np.float64) for f in _COLUMNS}
    for k, v in a.items():
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            raise InputError(f"{where}: pose column {k}[{bad[0]}] = {float(v[bad[0]])!r} is not finite")
    return a


def _block_times(where: str, start, end) -> tuple[float, float]:
    """An IQ block's ``(t0, t1)`` from its end poses, checked: Poses with finite fields, ``t0 <= t1``.

    Raises
    ------
    InputError
        Naming the pose and the field (a NaN time would otherwise reach the kernels' state).
    """
    for name, p in (("rx_pose_start", start), ("rx_pose_end", end)):
        if not isinstance(p, Pose):
            raise InputError(f"{where}: {name} must be a channel.Pose, got {type(p).__name__}")
        if not (math.isfinite(p.t_s) and all(map(math.isfinite, _POSE_VALUES(p)))):
            bad = next(f for f in _COLUMNS if not math.isfinite(getattr(p, f)))
            raise InputError(f"{where}: {name}.{bad}={getattr(p, bad)!r} is not finite")
    t0, t1 = float(start.t_s), float(end.t_s)
    if t1 < t0:
        raise InputError(f"{where}: rx_pose_end.t_s={t1!r} is before rx_pose_start.t_s={t0!r} (t1 < t0)")
    return t0, t1


def _check_tx_pose(p: Pose) -> None:
    """Refuse a transmitter pose with a field that is not a finite number (the receiver's are
    checked by :func:`_as_arrays`; a NaN here made every period NaN, or silently locked).

    Raises
    ------
    InputError
        Naming the field: ``Link: tx_pose.<field>=<value> is not a finite number``.
    """
    for f in _COLUMNS:
        v = getattr(p, f)
        try:
            ok = not isinstance(v, (bool, str, bytes)) and math.isfinite(v)
        except (TypeError, OverflowError):  # not a number, or an int beyond float range
            ok = False
        if not ok:
            raise InputError(f"Link: tx_pose.{f}={v!r} is not a finite number")


TRACK_DRAW_CHUNK = 64  # blocks of tracking draws generated per generator call (bounds the temporary)


def _grow_track_draws(u: np.ndarray, rng: np.random.Generator, blocks: int) -> np.ndarray:
    """``u`` (3 x n) with ``blocks`` more blocks of tracking draws appended, in one new array.

    The draws are those of ``blocks`` calls ``rng.uniform(size=(3, TRACK_BLOCK))`` in turn, each
    appended as 3 x ``TRACK_BLOCK`` columns (so every seed's stream stays as it was): the generator
    fills a ``(c, 3, TRACK_BLOCK)`` array in that order, which is laid out block by block. Appending
    one block at a time copied the whole array per block (quadratic in the span of a flight)."""
    n = u.shape[1]
    out = np.empty((3, n + blocks * TRACK_BLOCK))
    out[:, :n] = u
    pos = n
    for start in range(0, blocks, TRACK_DRAW_CHUNK):
        c = min(TRACK_DRAW_CHUNK, blocks - start)
        draws = rng.uniform(size=(c, 3, TRACK_BLOCK))
        out[:, pos:pos + c * TRACK_BLOCK] = draws.transpose(1, 0, 2).reshape(3, c * TRACK_BLOCK)
        pos += c * TRACK_BLOCK
    return out


class Link:
    """A channel realisation between one TX and one RX.

    Parameters
    ----------
    profile : Profile or str or path
        The channel description (a name or path is loaded with :func:`load_profile`).
    tx_pose : Pose
        The transmitter (the rover: ``up_m`` is its antenna height above the home point).
    rng : numpy.random.Generator
        Seeds the whole realisation (a seed reproduces it bit for bit).
    sounder : SounderConfig
        The waveform (sample rate and code length for both fidelities).
    geometry_step_s : float
        How ``apply_iq`` evaluates the large scale (geometry, patterns, ground, airframe,
        shadowing, Doppler). 0 (exact): at every block's start, end and every ``COARSE_STEP``
        samples, so the gain follows each block's poses. > 0 (grid): on a fixed grid of pose
        time, each node evaluated once (dead-reckoned from the block's end pose if it lies past
        it), which spreads the cost over the blocks, at the price of following a change of
        velocity up to one step late; ``GEOMETRY_STEP_S`` is a sound choice (1 m at 10 m/s).
    """

    def __init__(self, profile, tx_pose: Pose, rng: np.random.Generator, *, sounder: SounderConfig = SounderConfig(),
                 geometry_step_s: float = 0.0):
        if not isinstance(rng, np.random.Generator):
            raise ConfigError(f"Link: rng must be a numpy.random.Generator, got {type(rng).__name__}")
        if not isinstance(tx_pose, Pose):
            raise ConfigError(f"Link: tx_pose must be a channel.Pose, got {type(tx_pose).__name__}")
        _check_tx_pose(tx_pose)
        if not (isinstance(geometry_step_s, (int, float)) and 0.0 <= geometry_step_s <= 10.0):
            raise ConfigError(f"Link: geometry_step_s={geometry_step_s!r} must be within [0, 10] s")
        self.geometry_step_s = float(geometry_step_s)
        self.profile: Profile = load_profile(profile)
        self.tx_pose = tx_pose
        self.sounder = sounder
        p = self.profile
        level_rng, shadow_rng, fading_rng, dropout_rng, noise_rng, est_rng, track_rng = rng.spawn(7)
        self.tx_level_db = float(level_rng.normal(0.0, p.link.tx_level_sigma_db)) if p.link.tx_level_sigma_db else 0.0
        self.cfo_hz = p.impairments.cfo_hz + (float(level_rng.normal(0.0, p.impairments.cfo_sigma_hz))
                                              if p.impairments.cfo_sigma_hz else 0.0)
        self.shadow = ShadowField(p.shadowing.sigma_db, p.shadowing.correlation_m, shadow_rng, p.shadowing.n_components,
                                  p.shadowing.kernel)
        self.fading = RicianFading(p.fading.k_factor_db, p.fading.n_sinusoids, fading_rng) if p.fading.enabled else None
        d = p.dropout
        self.dropout = DropoutProcess(d.rate_hz, d.rate_per_mps, d.rate_per_dps, d.mean_duration_s, dropout_rng)
        self.noise_seed = np.uint64(noise_rng.integers(0, 2 ** 63))
        self._est_rng = est_rng
        self._track_rng = track_rng
        self._track_st = np.array([1.0, math.nan, 0.0, 0.0])  # _kernels_state.TRACK_STATE
        self._track_u = np.empty((3, 0))
        self._track_started = False
        self.wavelength_m = wavelength_m(p.link.carrier_hz)
        if p.noise.enabled:
            bw = p.noise.bandwidth_hz or sounder.sample_rate_hz
            noise_dbm = BOLTZMANN_DBM_HZ + 10 * math.log10(p.noise.temperature_k * bw) + p.noise.noise_figure_db
            level = float(level_rng.normal(0.0, p.noise.level_sigma_db)) if p.noise.level_sigma_db else 0.0
            self.iq_noise_db = noise_dbm + p.link.iq_scale_db + level
        else:
            self.iq_noise_db = -math.inf
        self.noise_bin_db = float(iq_noise_to_bin_db(self.iq_noise_db, sounder))
        # streaming state shared by both fidelities
        # the streaming state of both paths in one array (_kernels_block.STATE): the sample-clock
        # delay and carrier phase, the LOS and fading cycles (NaN: not started), the
        # last turn-rate evaluation (time NaN: none; its time, yaw and rate), the noise counter and
        # the stream time of its sample 0 (NaN: placed by the first block)
        self._st = np.array([0.0, 0.0, 0.0, math.nan, math.nan, math.nan, 0.0, 0.0, math.nan])
        # the input history the sample-clock delay reads (_kernels.apply_channel_kernel): without
        # an offset the delay stays at 0 and the sample before the block is all it needs
        self._clock_ring = np.zeros(CLOCK_RING if p.impairments.clock_ppm else 2, dtype=np.complex64)
        if p.impairments.clock_ppm < 0.0:  # a falling delay starts just under the wrap (ring size - 2)
            self._st[0] = self._clock_ring.size - 2.0 + p.impairments.clock_ppm * 1e-6
        self._block_args: tuple | None = None  # the rest of the realisation packed for _kernels_block
        self._nodes: dict[int, tuple] = {}  # geometry grid of apply_iq: node index -> large-scale values
        self._az_tables: tuple | None = None
        self._ls_args: tuple | None = None  # large_scale_kernel's parameters (built on first use)
        # False: apply_iq's gain grid by the plain-numpy path (the reference); the dropout and
        # loss-of-lock state machines are kernels in both (references: test_channel_kernels_state.py)
        self.use_kernels = True
        # per-period noise-level jitter: a function of the period index, shared by both fidelities
        self._jitter_db = (p.noise.jitter_db * noise_rng.standard_normal(JITTER_TABLE)
                           if p.noise.jitter_db else None)

    # ---- streaming state (views of self._st, named for the numpy path) ----------------------
    @property
    def _iq_state(self) -> np.ndarray:
        return self._st[0:2]

    @property
    def _iq_counter(self) -> np.uint64:
        return np.uint64(int(self._st[_ST_COUNTER]))

    @_iq_counter.setter
    def _iq_counter(self, value) -> None:
        self._st[_ST_COUNTER] = float(value)

    def _place_iq_origin(self, t0_s: float) -> float:
        """The stream time of noise sample 0 (numpy path; the block kernel does the same).

        Placed at the first block as ``t0 - counter / fs``, and again at a block that does not
        start where the samples so far end (a gap in the stream time), so the noise jitter
        follows the stream time; a contiguous stream from t = 0 keeps 0 (bit for bit as before).
        """
        fs = self.sounder.sample_rate_hz
        counter = float(self._iq_counter)
        origin = float(self._st[_ST_ORIGIN])
        if math.isnan(origin) or abs(t0_s - (origin + counter / fs)) > _kblock.origin_tolerance_s(t0_s, fs):
            self._st[_ST_ORIGIN] = t0_s - counter / fs
        return float(self._st[_ST_ORIGIN])

    @property
    def _iq_los_cycles(self) -> float:
        return float(self._st[_ST_LOS])

    @_iq_los_cycles.setter
    def _iq_los_cycles(self, value: float) -> None:
        self._st[_ST_LOS] = value

    @property
    def _iq_fading_cycles(self) -> float | None:
        v = float(self._st[_ST_FADING])
        return None if math.isnan(v) else v

    @_iq_fading_cycles.setter
    def _iq_fading_cycles(self, value: float) -> None:
        self._st[_ST_FADING] = value

    def _check_fading_range(self, where: str) -> None:
        """Refuse to go on once the IQ fading phase leaves the vectorised sine's range (NaN)."""
        c = self._iq_fading_cycles
        if c is not None:
            check_cycles(c, where)

    @property
    def _last_turn(self) -> tuple[float, float, float] | None:
        """The last turn-rate evaluation ``(t_s, yaw_deg, turn_dps)`` (None: none yet)."""
        t, yaw, rate = (float(v) for v in self._st[_ST_TURN:_ST_TURN + 3])
        return None if math.isnan(t) else (t, yaw, rate)

    @_last_turn.setter
    def _last_turn(self, value: tuple[float, float, float]) -> None:
        self._st[_ST_TURN:_ST_TURN + 3] = value

    # ---- the realisation at receiver poses ------------------------------------------------
    def _large_scale(self, a: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        p = self.profile
        tx = self.tx_pose.position_m
        rx = np.stack([a["east_m"], a["north_m"], a["up_m"]], axis=-1)
        ray = rx - tx  # leaves the TX towards the RX
        dist = np.linalg.norm(ray, axis=-1)
        horiz = np.hypot(ray[:, 0], ray[:, 1])
        elev = np.degrees(np.arctan2(ray[:, 2], horiz))
        azim = np.degrees(np.arctan2(ray[:, 0], ray[:, 1])) % 360.0
        fs = free_space_gain_db(dist, p.link.carrier_hz, p.link.distance_exponent) if p.link.free_space \
            else np.zeros_like(dist)
        if p.link.excess_distance_m:
            fs = fs - np.interp(dist, p.link.excess_distance_m, p.link.excess_loss_db)
        ant = p.antenna

        def tx_theta(direction):  # the rover's antenna is fixed in the world frame
            z = direction[:, 2] / np.maximum(np.linalg.norm(direction, axis=-1), 1e-12)
            z = z if ant.tx_axis == "up" else -z
            return np.degrees(np.arccos(np.clip(z, -1.0, 1.0)))

        rot = (body_to_enu_matrix(a["roll_deg"], a["pitch_deg"], a["yaw_deg"])
               if ant.attitude or ant.airframe_azimuth_deg else None)  # built once, used by every ray

        def rx_theta(direction):  # direction from the RX towards where the wave comes from
            if ant.attitude:
                th, _ = ray_angles_in_body(direction, a["roll_deg"], a["pitch_deg"], a["yaw_deg"],
                                           axis="down" if ant.rx_axis == "down" else "up", rot=rot)
                return th
            z = direction[:, 2] / np.maximum(np.linalg.norm(direction, axis=-1), 1e-12)
            z = z if ant.rx_axis == "up" else -z
            return np.degrees(np.arccos(np.clip(z, -1.0, 1.0)))

        g_tx = pattern_gain_db(ant.tx_pattern, tx_theta(ray))
        g_rx = pattern_gain_db(ant.rx_pattern, rx_theta(-ray))
        ground = np.zeros_like(dist)
        if p.ground.enabled:
            g = p.ground
            d1, d2, psi, image = two_ray_geometry(tx, rx, g.ground_up_m)
            refl_ray = image - tx
            image_tx = tx.copy()
            image_tx[2] = g.ground_up_m - (tx[2] - g.ground_up_m)
            g_tx2 = pattern_gain_db(ant.tx_pattern, tx_theta(refl_ray))
            g_rx2 = pattern_gain_db(ant.rx_pattern, rx_theta(image_tx - rx))
            gamma = fresnel_reflection(psi, p.link.carrier_hz, g.rel_permittivity, g.conductivity_s_m, g.polarization)
            gamma = gamma * roughness_factor(psi, p.link.carrier_hz, g.roughness_m)
            k = 2.0 * np.pi / self.wavelength_m
            ratio = 10.0 ** ((g_tx2 + g_rx2 - g_tx - g_rx) / 20.0) * (d1 / d2) * gamma * np.exp(-1j * k * (d2 - d1))
            ground = 20.0 * np.log10(np.maximum(np.abs(1.0 + ratio), 1e-6))
        airframe = np.zeros_like(dist)
        if ant.airframe_elevation_deg:
            airframe = np.interp(elev, ant.airframe_elevation_deg, ant.airframe_gain_db)
        if ant.airframe_azimuth_deg:
            airframe = airframe + self._airframe_azimuth(-ray, elev, a, rot)
        shadow = self.shadow(rx) if p.shadowing.sigma_db else np.zeros_like(dist)
        v_rel = np.stack([a["ve_mps"], a["vn_mps"], a["vu_mps"]], axis=-1) - self.tx_pose.velocity_mps
        unit = ray / np.maximum(dist, 1e-9)[:, None]
        doppler = -(v_rel * unit).sum(axis=-1) / self.wavelength_m
        max_doppler = np.linalg.norm(v_rel, axis=-1) / self.wavelength_m + p.fading.min_doppler_hz
        return {"distance_m": dist, "elevation_deg": elev, "azimuth_deg": azim, "free_space_db": fs,
                "antenna_tx_db": g_tx, "antenna_rx_db": g_rx, "ground_db": ground, "airframe_db": airframe,
                "shadowing_db": shadow, "doppler_hz": doppler, "max_doppler_hz": max_doppler}

    def _airframe_azimuth(self, to_tx: np.ndarray, elev: np.ndarray, a: dict, rot=None) -> np.ndarray:
        """Airframe gain against the body azimuth of the TX, blended from low to high elevation."""
        ant = self.profile.antenna
        _, phi = ray_angles_in_body(to_tx, a["roll_deg"], a["pitch_deg"], a["yaw_deg"], rot=rot)
        nodes, low_t, high_t = self._azimuth_tables()
        low = np.interp(phi, nodes, low_t, period=360.0)
        high = np.interp(phi, nodes, high_t, period=360.0)
        lo, hi = ant.airframe_blend_deg
        w = np.clip((elev - lo) / (hi - lo), 0.0, 1.0)
        return (1.0 - w) * low + w * high

    def _azimuth_tables(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The airframe azimuth tables closed over 360 degrees (built once)."""
        if self._az_tables is None:
            ant = self.profile.antenna
            az = np.asarray(ant.airframe_azimuth_deg)
            self._az_tables = (np.append(az, az[0] + 360.0),
                               np.append(ant.airframe_azimuth_low_db, ant.airframe_azimuth_low_db[0]),
                               np.append(ant.airframe_azimuth_high_db, ant.airframe_azimuth_high_db[0]))
        return self._az_tables

    def _turn_rates(self, a: dict[str, np.ndarray]) -> np.ndarray:
        """Yaw rates (deg/s) at times ``a["t_s"]``: backward differences from the evaluation
        before each (across calls too). A time equal to the one before it (a block's first node
        is the previous block's last) keeps that evaluation's rate: a zero time step says nothing
        of the yaw rate, and a 0 there would hide the turn from the block's first dropout check
        (the reference of ``_kernels_scale.large_scale_kernel``'s turn rate)."""
        t, yaw = a["t_s"], a["yaw_deg"]
        prev_t, prev_yaw, prev_rate = self._last_turn if self._last_turn is not None else (t[0], yaw[0], 0.0)
        tt = np.concatenate([[prev_t], t])
        yy = np.concatenate([[prev_yaw], yaw])
        dy = (np.diff(yy) + 180.0) % 360.0 - 180.0
        dt = np.diff(tt)
        step = dt > 0
        raw = dy / np.where(step, dt, 1.0)
        # each time takes the rate of the last one at or before it with a time step (none: prev_rate)
        src = np.maximum.accumulate(np.where(step, np.arange(t.size), -1))
        rate = np.where(src >= 0, raw[np.maximum(src, 0)], prev_rate)
        self._last_turn = (float(t[-1]), float(yaw[-1]), float(rate[-1]))
        return rate

    def _evaluate(self, a: dict[str, np.ndarray], *, period_s: float) -> dict[str, np.ndarray]:
        """Every component at times ``a["t_s"]`` (increasing), advancing the streaming parts."""
        p = self.profile
        c = self._large_scale(a)
        n = a["t_s"].size
        fading_db = np.zeros(n)
        if self.fading is not None:
            cyc_end = np.empty(n)
            for i in range(n):
                cyc_end[i] = self.fading.advance(float(a["t_s"][i]), float(c["max_doppler_hz"][i]))
            span = c["max_doppler_hz"] * period_s
            grid = cyc_end[:, None] - span[:, None] * np.linspace(1.0, 0.0, FADING_POINTS)[None, :]
            # the correlator integrates the period coherently (its carrier loop removes the LOS
            # Doppler only): the power of the period's mean gain, not the mean of its power
            fading_db = 20.0 * np.log10(np.maximum(np.abs(np.mean(self.fading.gains(grid), axis=1)), 1e-6))
        turn = self._turn_rates(a)
        speed = np.hypot(a["ve_mps"], a["vn_mps"])
        dropped = self.dropout.dropped_many(a["t_s"], speed, turn)
        path = (c["free_space_db"] + c["antenna_tx_db"] + c["antenna_rx_db"] + c["ground_db"] + c["airframe_db"]
                + c["shadowing_db"] + fading_db - np.where(dropped, p.dropout.depth_db, 0.0))
        iq_gain = p.link.tx_power_dbm + self.tx_level_db + p.link.iq_scale_db + path
        c.update(fading_db=fading_db, dropped=dropped, path_gain_db=path, iq_gain_db=iq_gain,
                 signal_db=REF_POWER_DB + iq_gain)
        return c

    def _track_draws(self, k_first: int, k_max: int) -> None:
        """Extend the per-period draws of the tracking process up to period ``k_max``.

        They are drawn in period order, in blocks, from the realisation's generator, so period
        ``k`` gets the same draws however the periods are visited (per period by ``measure``,
        per IQ block by ``apply_iq``). ``k_first`` is the first period of the call: the first
        call places the draws' start (period 0, or ``k_first`` when it starts at or beyond
        ``fading.FAR_ORIGIN_S`` or below -1). Draws of periods before the last one the
        process has seen are never read again and are released, so memory stays bounded.
        """
        st = self._track_st
        if not self._track_started:
            self._track_started = True
            # period -1 (measure's half-period shift at t = 0) has always read the last
            # column drawn (numba wraps the index); kept, so every seed's stream stays as it was
            st[3] = 0.0 if -1 <= k_first and k_first * self.sounder.period_s < FAR_ORIGIN_S else float(k_first)
        base = int(st[3])
        if not math.isnan(st[1]):
            old = (int(st[1]) - base) // TRACK_BLOCK * TRACK_BLOCK
            if old > 0:
                self._track_u = self._track_u[:, old:].copy()
                base += old
                st[3] = float(base)
        have = self._track_u.shape[1]
        if base + have <= k_max:
            blocks = (k_max - base - have) // TRACK_BLOCK + 1  # as many as the one-block-at-a-time loop drew
            self._track_u = _grow_track_draws(self._track_u, self._track_rng, blocks)

    def set_cfo_hz(self, cfo_hz: float) -> None:
        """Change the link's fixed carrier offset (Hz), e.g. to add a TX/RX tuning difference.

        The IQ path's carrier phase carries on from where it is (no phase step); the block
        kernel's packed constants are rebuilt at the next block.
        """
        if not math.isfinite(cfo_hz):
            raise ConfigError(f"Link.set_cfo_hz: {cfo_hz!r} is not finite")
        self.cfo_hz = float(cfo_hz)
        self._block_args = None  # packed once from cfo_hz: pack again

    def _tracking_on(self) -> bool:
        rx = self.profile.receiver
        return rx.track_level_db > -200.0 or bool(rx.overhead_unlock)

    def tracking_loss_db(self, period: np.ndarray, signal_db: np.ndarray, elevation_deg=None) -> np.ndarray:
        """Loss of the correlation peak (dB, 0 while tracking) of sounder periods ``period``.

        The receiver's loop state is a level-driven two-state process over sounder periods:
        at each new period it is redrawn with probability ``dt / track_hold_s`` from
        ``P(track) = 1 / (1 + exp(-(signal - track_level) / track_width))``; off lock the loops
        still pull in part of the peak, a loss drawn evenly up to ``track_depth_db`` per period.
        ``period`` must not decrease across calls; a period seen before keeps its state (the
        level of its first visit decides). Near overhead (``overhead_elevation_deg``, from the
        real flights: the receiver loses lock there with the signal well above its level),
        ``P(track)`` is further multiplied by ``1 - overhead_unlock(elevation)``. Both fidelities
        read this one process (``_kernels_state.tracking_kernel``).
        """
        rx = self.profile.receiver
        period = np.ascontiguousarray(period, dtype=np.int64)
        out = np.zeros(period.size)
        if not self._tracking_on() or period.size == 0:
            return out
        self._track_draws(int(period[0]), int(period.max()))

        def per_period(v):  # a value per entry (a scalar applies to all)
            return np.ascontiguousarray(np.broadcast_to(np.asarray(v, dtype=np.float64), period.shape))

        elevation = per_period(0.0 if elevation_deg is None else elevation_deg)
        _kstate.tracking_kernel(period, per_period(signal_db), elevation, elevation_deg is not None,
                                self._track_u, rx.track_level_db, rx.track_width_db, rx.track_hold_s,
                                rx.track_depth_db, self.sounder.period_s, *self._overhead_tables(),
                                self._track_st, out)
        return out

    def _overhead_tables(self) -> tuple[np.ndarray, np.ndarray]:
        rx = self.profile.receiver
        if not rx.overhead_unlock:
            return np.empty(0), np.empty(0)
        return (np.ascontiguousarray(rx.overhead_elevation_deg, dtype=np.float64),
                np.ascontiguousarray(rx.overhead_unlock, dtype=np.float64))

    def period_index(self, t_s) -> np.ndarray:
        """Index of the sounder period holding stream time ``t_s``."""
        return np.floor(np.asarray(t_s, dtype=np.float64) / self.sounder.period_s).astype(np.int64)

    def noise_jitter_db(self, t_s) -> np.ndarray:
        """The noise-level jitter (dB) of the sounder periods containing times ``t_s``."""
        t = np.asarray(t_s, dtype=np.float64)
        if self._jitter_db is None:
            return np.zeros_like(t)
        k = np.floor(t / self.sounder.period_s).astype(np.int64) % JITTER_TABLE
        return self._jitter_db[k]

    def _check_time_order(self, t_s: np.ndarray, where: str) -> None:
        """Refuse times that go back, within the call or behind the link's last evaluation.

        The fading, dropout and loss-of-lock processes only move forward: a time behind them
        froze the fading and dropped no period, silently. An equal time is allowed.
        """
        back = np.flatnonzero(np.diff(t_s) < 0)
        if back.size:
            k = int(back[0]) + 1
            raise InputError(f"{where}: times go back: t_s[{k}] = {t_s[k]!r} after t_s[{k - 1}] = {t_s[k - 1]!r}")
        last = self._last_turn
        if last is not None and t_s[0] < last[0]:
            raise InputError(f"{where}: t_s = {t_s[0]!r} is before the link's last evaluated time {last[0]!r} "
                             "(a link moves forward in time only: make a new Link to start again)")

    def state(self, rx_pose: Pose) -> LinkState:
        """The realisation at one receiver pose (advances the fading and dropout processes).

        Raises
        ------
        InputError
            A pose field is not finite, or its time is before the link's last evaluated time.
        """
        a = _as_arrays(rx_pose, "Link.state")
        self._check_time_order(a["t_s"], "Link.state")
        c = self._evaluate(a, period_s=self.sounder.period_s)
        snr = snr_chip_db(c["signal_db"], self.noise_bin_db, self.sounder)
        return LinkState(t_s=float(rx_pose.t_s), **{k: (bool(v[0]) if k == "dropped" else float(v[0]))
                                                    for k, v in c.items()},
                         iq_noise_db=self.iq_noise_db, noise_bin_db=self.noise_bin_db, snr_db=float(snr[0]))

    def measure_many(self, rx_poses) -> dict[str, np.ndarray]:
        """Measurement fidelity for a sequence of periods (poses, a PoseTrack or a dict of arrays).

        A dict needs the columns ``t_s, east_m, north_m, up_m``; the attitude and velocity
        columns default to a :class:`Pose`'s (0). Every value must be finite (else
        :class:`InputError`, naming the column).

        Returns arrays ``t_s, power_db, quality_db, snr_db, locked`` and the geometry
        ``distance_m, elevation_deg, signal_db, dropped``.

        Raises
        ------
        InputError
            No poses, a non-finite value, or times that go back (within the call, or before
            the link's last evaluated time).
        """
        a = _as_arrays(rx_poses, "Link.measure_many")
        if a["t_s"].size == 0:
            raise InputError("Link.measure_many: no poses")
        self._check_time_order(a["t_s"], "Link.measure_many")
        c = self._evaluate(a, period_s=self.sounder.period_s)
        noise = self.noise_bin_db + self.noise_jitter_db(a["t_s"] - 0.5 * self.sounder.period_s)
        # the period ending at each pose: the same index the IQ path gives its samples
        # the loops follow the large-scale level (fading excluded), like apply_iq's
        loss = self.tracking_loss_db(self.period_index(a["t_s"] - 0.5 * self.sounder.period_s),
                                     c["signal_db"] - c["fading_db"], c["elevation_deg"])
        seen = c["signal_db"] - loss
        if self.profile.receiver.off_lock == "decorrelate":
            # what a dropout or the loss of lock took from the peak stays in the period as noise
            drop_db = np.where(c["dropped"], self.profile.dropout.depth_db, 0.0)
            noise = self._with_decorrelated(noise, c["signal_db"] + drop_db, loss + drop_db)
        power, quality = estimate(seen, noise, self._est_rng, self.sounder.n_chips)
        return {"t_s": a["t_s"], "power_db": power, "quality_db": quality,
                "snr_db": snr_chip_db(c["signal_db"], self.noise_bin_db, self.sounder),
                "locked": quality >= self.profile.receiver.lock_quality_db,
                "distance_m": c["distance_m"], "elevation_deg": c["elevation_deg"],
                "signal_db": c["signal_db"], "dropped": c["dropped"]}

    def _with_decorrelated(self, noise_bin_db: np.ndarray, signal_db: np.ndarray, loss_db: np.ndarray) -> np.ndarray:
        """The per-bin level under ``off_lock = "decorrelate"``: the noise plus the part of the
        signal's energy (``signal_db``, before the loss) that the peak lost, ``1 - 10^(-loss/10)``
        of it, spread over the bins (:func:`channel.estimator.decorrelated_bin_db`); a period
        without loss keeps the noise."""
        lost_fraction = -np.expm1(-loss_db * (math.log(10.0) / 10.0))
        spread = 10.0 ** (decorrelated_bin_db(signal_db, self.sounder) / 10.0) * lost_fraction
        return 10.0 * np.log10(10.0 ** (noise_bin_db / 10.0) + spread)

    def measure(self, rx_pose: Pose) -> dict:
        """What the sounder reports for the period ending at ``rx_pose`` (measurement fidelity).

        Returns ``{"t_s", "power_db", "quality_db", "snr_db", "locked"}``.
        """
        m = self.measure_many([rx_pose])
        return {"t_s": float(rx_pose.t_s), "power_db": float(m["power_db"][0]),
                "quality_db": float(m["quality_db"][0]), "snr_db": float(m["snr_db"][0]),
                "locked": bool(m["locked"][0])}

    # ---- IQ fidelity ----------------------------------------------------------------------
    def apply_iq(self, tx_iq: np.ndarray, rx_pose_start: Pose, rx_pose_end: Pose) -> np.ndarray:
        """Apply the channel to a block of transmitted samples (IQ fidelity), complex64 out.

        The block's samples are spread evenly from ``rx_pose_start.t_s`` to ``rx_pose_end.t_s``
        (poses interpolated between them). Successive calls continue one stream: the carrier
        phase, the fractional delay, the fading and the noise carry over, so processing in
        chunks equals processing at once. The poses must be finite and ``rx_pose_start.t_s <=
        rx_pose_end.t_s`` (else :class:`InputError`, the link's state untouched).
        """
        x = np.asarray(tx_iq)
        if x.ndim != 1:
            raise InputError(f"Link.apply_iq: expected a 1-D sample array, got shape {x.shape}")
        if not np.iscomplexobj(x) and x.size:
            raise InputError(f"Link.apply_iq: expected complex samples, got {x.dtype}")
        _block_times("Link.apply_iq", rx_pose_start, rx_pose_end)
        x = np.ascontiguousarray(x, dtype=np.complex64)
        n = x.size
        out = np.empty(n, dtype=np.complex64)
        if n == 0:
            return out
        if self.use_kernels:
            status = _kblock.iq_apply_block(x, out, *self._block_call(n, rx_pose_start, rx_pose_end), self.noise_seed,
                                            self._clock_ring)
            if status:
                raise ChannelError(f"Link.apply_iq: {_kblock.STATUS[status]}")  # never: _block_call draws ahead
            return out
        gain = self.iq_gains(n, rx_pose_start, rx_pose_end)
        fs = self.sounder.sample_rate_hz
        dphase = 2.0 * math.pi * self.cfo_hz / fs  # the LOS Doppler phase is in the gain grid
        dmu = self.profile.impairments.clock_ppm * 1e-6
        n_seg = gain["re"].size - 1
        origin_s = self._place_iq_origin(float(rx_pose_start.t_s))
        if math.isfinite(self.iq_noise_db):
            # the noise level of the sounder period holding each segment's first sample (stream time)
            first = float(self._iq_counter) + np.arange(n_seg) * GRID_STEP
            jitter = self.noise_jitter_db(origin_s + first / fs)
            sigma = np.sqrt(10.0 ** ((self.iq_noise_db + jitter) / 10.0) / 2.0)
        else:
            sigma = np.zeros(n_seg)
        if self.profile.receiver.off_lock == "decorrelate":
            # what dropouts and the loss of lock took from the coherent gain stays as noise: the
            # segment's own sample power at that gain
            seg = np.minimum(np.arange(n) // GRID_STEP, n_seg - 1)
            px = np.bincount(seg, weights=np.abs(x.astype(np.complex128)) ** 2, minlength=n_seg) / \
                np.maximum(np.bincount(seg, minlength=n_seg), 1)
            sigma = np.sqrt(sigma ** 2 + 0.5 * gain["spread"][:n_seg] * px)
        # the grid's last point lies at sample n (end_at_n): a partial last segment reaches it
        _kernels.apply_channel_kernel(x, out, self._iq_state, self._clock_ring, gain["re"], gain["im"], GRID_STEP, dmu,
                                      dphase, sigma, self.noise_seed, self._iq_counter,
                                      self.profile.impairments.clip_level, True)
        self._iq_counter = np.uint64(self._iq_counter + np.uint64(n))
        return out

    def iq_gains(self, n: int, rx_pose_start: Pose, rx_pose_end: Pose) -> dict[str, np.ndarray]:
        """The complex gain grid (every ``GRID_STEP`` samples) ``apply_iq`` uses for an ``n``-sample block.

        Generating it is the realisation's job; applying it is the kernel's. The large-scale part
        (geometry, patterns, ground, airframe, shadowing, Doppler) is evaluated on a fixed time
        grid, every ``GEOMETRY_STEP_S`` of pose time, and interpolated in dB; a node is evaluated
        once, when a block first reaches it (a node past the block's end is dead-reckoned from
        the end pose with its velocity), so its cost is spread over the blocks. Dropouts are
        evaluated every ``DROPOUT_STEP`` samples, the loss of lock per sounder period, the
        fading every ``FADING_STEP`` samples (interpolated); the LOS Doppler phase on the fine
        grid. All of it continues across blocks; the kernel adds the fixed carrier offset.
        """
        if n < 1:
            raise InputError(f"Link.iq_gains: n={n} must be at least 1")
        _block_times("Link.iq_gains", rx_pose_start, rx_pose_end)
        if not self.use_kernels:
            return self._iq_gains_numpy(n, rx_pose_start, rx_pose_end)
        status, re, im, f_los, dropped, spread = _kblock.iq_gains_block(n, *self._block_call(n, rx_pose_start,
                                                                                           rx_pose_end))
        if status:
            raise ChannelError(f"Link.iq_gains: {_kblock.STATUS[status]}")  # never: _block_call draws ahead
        return {"re": re, "im": im, "doppler_hz": f_los, "dropped": dropped, "spread": spread}

    def _block_call(self, n: int, start: Pose, end: Pose) -> tuple:
        """The arguments of ``_kernels_block`` for an ``n``-sample block (``n >= 1``) after its
        ``x``/``n``: draws what the block's dropouts and loss of lock may need, ahead."""
        t0, t1 = float(start.t_s), float(end.t_s)
        self._check_fading_range("Link.apply_iq")
        if self.geometry_step_s > 0.0:
            nodes = self._geometry_rows(t0, t1, start, end)
        else:
            nodes = _NO_NODES
        if self.dropout.max_rate_hz > 0.0:  # the block's dropout times lie in [t0, t1)
            self.dropout.ensure(t0, t1 + abs(t1 - t0) + 1e-6)
        if self._block_flags_track:
            self._track_draws(math.floor(t0 / self.sounder.period_s), math.floor(t1 / self.sounder.period_s) + 1)
        poses = np.array((_POSE_VALUES(start), _POSE_VALUES(end)), dtype=np.float64)
        return (t0, t1, poses, *self._kernel_args(), nodes, *self._packed_block(), self._st, self.dropout.candidates,
                self.dropout.state, self._track_u, self._track_st)

    @property
    def _block_flags_track(self) -> bool:
        return bool(self.profile.receiver.track_iq and self._tracking_on())

    def _packed_block(self) -> tuple[np.ndarray, np.ndarray]:
        """The realisation's constants for ``_kernels_block`` beyond the large scale (built once)."""
        if self._block_args is None:
            p, d, rx = self.profile, self.dropout, self.profile.receiver
            fs = self.sounder.sample_rate_hz
            dphase = 2.0 * math.pi * self.cfo_hz / fs
            rot_re, rot_im = np.empty(GRID_STEP), np.empty(GRID_STEP)
            _kernels.phasor_table(GRID_STEP, dphase, rot_re, rot_im)
            fad = self.fading
            scalars = {"period_s": self.sounder.period_s, "fs_hz": fs,
                       "los_amp": fad.los_amplitude if fad is not None else 1.0,
                       "diffuse_amp": fad.diffuse_amplitude if fad is not None else 0.0,
                       "depth_db": p.dropout.depth_db, "noise_db": self.iq_noise_db,
                       "dmu": p.impairments.clock_ppm * 1e-6, "dphase": dphase, "clip": p.impairments.clip_level,
                       "ref_power_db": REF_POWER_DB, "track_level_db": rx.track_level_db,
                       "track_width_db": rx.track_width_db, "track_hold_s": rx.track_hold_s,
                       "track_depth_db": rx.track_depth_db, "drop_rate_hz": d.rate_hz, "drop_per_mps": d.rate_per_mps,
                       "drop_per_dps": d.rate_per_dps, "drop_max_rate_hz": d.max_rate_hz}
            flags = {"grid_step": GRID_STEP, "fading_step": FADING_STEP, "drop_step": DROPOUT_STEP,
                     "coarse_step": COARSE_STEP, "fading": fad is not None, "dropout": d.max_rate_hz > 0.0,
                     "track": self._block_flags_track, "noise": math.isfinite(self.iq_noise_db),
                     "decorrelate": rx.off_lock == "decorrelate"}
            ov_elev, ov_unlock = self._overhead_tables()
            tables = {"rot_re": rot_re, "rot_im": rot_im,
                      "cos_angles": fad.cos_angles if fad is not None else np.empty(0),
                      "phases": fad.phases if fad is not None else np.empty(0),
                      "jitter_db": self._jitter_db if self._jitter_db is not None else np.empty(0),
                      "ov_elev": ov_elev, "ov_unlock": ov_unlock}
            self._block_args = _kscale.pack([float(scalars[k]) for k in _kblock.BLOCK_SCALARS],
                                            [int(flags[k]) for k in _kblock.BLOCK_FLAGS],
                                            [tables[k] for k in _kblock.BLOCK_TABLES])
        return self._block_args

    def _iq_gains_numpy(self, n: int, rx_pose_start: Pose, rx_pose_end: Pose) -> dict[str, np.ndarray]:
        """``iq_gains`` by plain numpy (the reference of the kernel path, ``use_kernels = False``)."""
        k = -(-n // GRID_STEP) + 1
        idx = np.minimum(np.arange(k) * GRID_STEP, n).astype(np.float64)
        t0, t1 = float(rx_pose_start.t_s), float(rx_pose_end.t_s)
        self._check_fading_range("Link.apply_iq")
        span = t1 - t0
        t_fine = t0 + (idx / n) * span
        p = self.profile
        if self.geometry_step_s > 0.0:
            nodes = self._geometry_nodes(t0, t1, rx_pose_start, rx_pose_end)
        else:
            nodes = self._block_nodes(n, t0, t1, rx_pose_start, rx_pose_end)
        nt = nodes["t_s"]
        amp_db = np.interp(t_fine, nt, nodes["amp_db"])
        before_db = amp_db
        # dropouts on a coarser grid, held over each step
        if self.dropout.max_rate_hz > 0.0:
            d_idx = np.arange(0, n, DROPOUT_STEP, dtype=np.float64)
            d_t = t0 + (d_idx / n) * span
            speed = np.interp(d_t, nt, nodes["speed_mps"])
            turn = np.interp(d_t, nt, nodes["turn_dps"])
            dropped_c = np.array([self.dropout.dropped(float(t), float(v), float(r))
                                  for t, v, r in zip(d_t, speed, turn)], dtype=bool)
            dropped = dropped_c[np.minimum((idx // DROPOUT_STEP).astype(np.int64), dropped_c.size - 1)]
            amp_db = amp_db - np.where(dropped, p.dropout.depth_db, 0.0)
        else:
            dropped = np.zeros(k, dtype=bool)
        if p.receiver.track_iq and self._tracking_on():
            # the receiver's loss of lock, one state per sounder period of the block
            per = self.period_index(t_fine)
            uniq, first = np.unique(per, return_index=True)
            elev = np.interp(t_fine[first], nt, nodes["elevation_deg"])
            loss = self.tracking_loss_db(uniq, REF_POWER_DB + amp_db[first], elev)
            amp_db = amp_db - loss[np.searchsorted(uniq, per)]
        dt = np.diff(idx) / self.sounder.sample_rate_hz
        # LOS Doppler: the phase of the integrated radial velocity, continuous across blocks
        f_los = np.interp(t_fine, nt, nodes["doppler_hz"])
        if self._iq_los_cycles is None:
            self._iq_los_cycles = 0.0
        los = self._iq_los_cycles + np.concatenate([[0.0], np.cumsum(0.5 * (f_los[1:] + f_los[:-1]) * dt)])
        self._iq_los_cycles = float(los[-1] % 1.0)
        if self.fading is not None:
            f_idx = np.append(np.arange(0, n, FADING_STEP, dtype=np.float64), float(n))
            f_max = np.interp(t0 + (f_idx / n) * span, nt, nodes["max_doppler_hz"])
            steps = 0.5 * (f_max[1:] + f_max[:-1]) * (np.diff(f_idx) / self.sounder.sample_rate_hz)
            if self._iq_fading_cycles is None:  # like measure()
                self._iq_fading_cycles = start_cycles(float(f_max[0]), t0)
            cycles = self._iq_fading_cycles + np.concatenate([[0.0], np.cumsum(steps)])
            self._iq_fading_cycles = float(cycles[-1])
            fad = self.fading
            sc = (fad.cos_angles, fad.phases, fad.los_amplitude, fad.diffuse_amplitude)
        else:
            f_idx = cycles = np.empty(0)
            sc = (np.empty(0), np.empty(0), 1.0, 0.0)
        re, im = np.empty(k), np.empty(k)
        _kernels.compose_gain_kernel(amp_db, los, idx, f_idx, cycles, *sc, re, im)
        spread = np.zeros(k)
        if p.receiver.off_lock == "decorrelate":  # the energy the losses took, as noise (apply_iq)
            spread = 10.0 ** (before_db / 10.0) * -np.expm1((amp_db - before_db) * (math.log(10.0) / 10.0))
        return {"re": re, "im": im,
                "doppler_hz": f_los, "dropped": dropped, "spread": spread}

    @staticmethod
    def _interpolated(tt: np.ndarray, t0: float, t1: float, start: Pose, end: Pose) -> dict[str, np.ndarray]:
        """Poses at times ``tt`` between ``start`` and ``end`` (dead-reckoned outside them)."""
        span = t1 - t0
        a = {"t_s": tt}
        w = np.clip((tt - t0) / span, 0.0, 1.0) if span > 0 else np.zeros_like(tt)
        for f in PoseTrack.FIELDS:
            v0, v1 = getattr(start, f), getattr(end, f)
            if f == "yaw_deg":
                v1 = v0 + ((v1 - v0 + 180.0) % 360.0 - 180.0)
            a[f] = v0 + w * (v1 - v0)
        for f, v in (("east_m", "ve_mps"), ("north_m", "vn_mps"), ("up_m", "vu_mps")):
            a[f] = a[f] + np.where(tt < t0, (tt - t0) * getattr(start, v), 0.0) \
                + np.where(tt > t1, (tt - t1) * getattr(end, v), 0.0)
        return a

    def _node_values(self, a: dict[str, np.ndarray]) -> np.ndarray:
        """Rows ``(amp_db, doppler_hz, max_doppler_hz, speed_mps, turn_dps, elevation_deg)`` at poses ``a``."""
        c = self._large_scale(a)
        p = self.profile
        amp = (p.link.tx_power_dbm + self.tx_level_db + p.link.iq_scale_db + c["free_space_db"]
               + c["antenna_tx_db"] + c["antenna_rx_db"] + c["ground_db"] + c["airframe_db"] + c["shadowing_db"])
        return np.stack([amp, c["doppler_hz"], c["max_doppler_hz"], np.hypot(a["ve_mps"], a["vn_mps"]),
                         self._turn_rates(a), c["elevation_deg"]], axis=1)

    @staticmethod
    def _node_dict(t: np.ndarray, rows: np.ndarray) -> dict[str, np.ndarray]:
        return {"t_s": t, "amp_db": rows[:, 0], "doppler_hz": rows[:, 1], "max_doppler_hz": rows[:, 2],
                "speed_mps": rows[:, 3], "turn_dps": rows[:, 4], "elevation_deg": rows[:, 5]}

    def _kernel_args(self) -> tuple[np.ndarray, np.ndarray]:
        """The realisation's large-scale parameters packed for ``large_scale_kernel`` (built once)."""
        if self._ls_args is None:
            p, ant, g = self.profile, self.profile.antenna, self.profile.ground
            theta = np.asarray(pattern_table_columns()["theta_deg"], dtype=np.float64)

            def pattern(name):
                kind = {"isotropic": _kscale.PATTERN_ISOTROPIC, "dipole": _kscale.PATTERN_DIPOLE}.get(
                    name, _kscale.PATTERN_TABLE)
                table = pattern_gain_db(name, theta) if kind == _kscale.PATTERN_TABLE else np.zeros(theta.size)
                return kind, table

            tx_kind, tx_table = pattern(ant.tx_pattern)
            rx_kind, rx_table = pattern(ant.rx_pattern)
            eps = g.rel_permittivity - 1j * 60.0 * self.wavelength_m * g.conductivity_s_m
            az, low, high = self._azimuth_tables() if ant.airframe_azimuth_deg else (np.empty(0),) * 3
            blend_lo, blend_hi = ant.airframe_blend_deg
            scalars = {"lam": self.wavelength_m, "amp_offset_db": p.link.tx_power_dbm + self.tx_level_db
                       + p.link.iq_scale_db, "fs_exponent": p.link.distance_exponent, "ground_up_m": g.ground_up_m,
                       "eps_re": eps.real, "eps_im": eps.imag, "roughness_m": g.roughness_m,
                       "blend_lo": blend_lo, "blend_hi": blend_hi, "shadow_sigma": p.shadowing.sigma_db,
                       "shadow_scale": self.shadow.scale, "min_doppler_hz": p.fading.min_doppler_hz,
                       **dict(zip(("tx_e", "tx_n", "tx_u"), self.tx_pose.position_m)),
                       **dict(zip(("tx_ve", "tx_vn", "tx_vu"), self.tx_pose.velocity_mps))}
            flags = {"free_space": p.link.free_space, "tx_kind": tx_kind, "tx_up": ant.tx_axis == "up",
                     "rx_kind": rx_kind, "rx_up": ant.rx_axis == "up", "attitude": ant.attitude,
                     "ground": g.enabled, "vertical": g.polarization == "vertical"}
            tables = {"exc_d": p.link.excess_distance_m, "exc_db": p.link.excess_loss_db, "theta_grid": theta,
                      "tx_table": tx_table, "rx_table": rx_table, "af_elev": ant.airframe_elevation_deg,
                      "af_gain": ant.airframe_gain_db, "az_nodes": az, "az_low": low, "az_high": high,
                      "wave_vectors": self.shadow.wave_vectors, "shadow_phases": self.shadow.phases}
            self._ls_args = _kscale.pack([float(scalars[k]) for k in _kscale.SCALE_SCALARS],
                                         [int(flags[k]) for k in _kscale.SCALE_FLAGS],
                                         [tables[k] for k in _kscale.SCALE_TABLES])
        return self._ls_args

    def _node_rows(self, tt: np.ndarray, t0: float, t1: float, start: Pose, end: Pose) -> np.ndarray:
        """``_node_values`` of the poses interpolated at ``tt``: the numba kernel, or the numpy path."""
        if not self.use_kernels:
            return self._node_values(self._interpolated(tt, t0, t1, start, end))
        rows = np.empty((tt.size, 7))
        ends = [np.array([getattr(q, f) for f in PoseTrack.FIELDS], dtype=np.float64) for q in (start, end)]
        prev_t, prev_yaw, prev_rate = self._last_turn if self._last_turn is not None else (math.nan, math.nan, 0.0)
        _kscale.large_scale_kernel(tt, t0, t1, ends[0], ends[1], *self._kernel_args(), prev_t, prev_yaw, prev_rate,
                                   rows)
        self._last_turn = (float(tt[-1]), float(rows[-1, 6]), float(rows[-1, 4]))
        return rows[:, :6]

    def _block_nodes(self, n: int, t0: float, t1: float, start: Pose, end: Pose) -> dict[str, np.ndarray]:
        """Exact mode: the large scale at the block's start, end and every ``COARSE_STEP`` samples."""
        coarse = np.append(np.arange(0, n, COARSE_STEP, dtype=np.float64), float(n))
        tt = t0 + (coarse / n) * (t1 - t0)
        return self._node_dict(tt, self._node_rows(tt, t0, t1, start, end))

    def _geometry_nodes(self, t0: float, t1: float, start: Pose, end: Pose) -> dict[str, np.ndarray]:
        """Large-scale values at the grid nodes covering ``[t0, t1]`` (evaluated once, cached)."""
        rows = self._geometry_rows(t0, t1, start, end)
        return self._node_dict(rows[:, 0], rows[:, 1:])

    def _geometry_rows(self, t0: float, t1: float, start: Pose, end: Pose) -> np.ndarray:
        """``_geometry_nodes`` as rows ``(t_s, NODE_COLUMNS...)``."""
        step = self.geometry_step_s
        k0 = math.floor(t0 / step + 1e-9)
        k1 = max(math.ceil(t1 / step - 1e-9), k0 + 1)
        cache = self._nodes
        missing = [k for k in range(k0, k1 + 1) if k not in cache]
        if missing:
            tt = np.array(missing, dtype=np.float64) * step
            rows = self._node_rows(tt, t0, t1, start, end)
            for i, kk in enumerate(missing):
                cache[kk] = tuple(rows[i])
            for kk in [kk for kk in cache if kk < k0 - 2]:  # keep the cache small
                del cache[kk]
        rows = np.array([cache[kk] for kk in range(k0, k1 + 1)])
        return np.column_stack([np.arange(k0, k1 + 1, dtype=np.float64) * step, rows])
