"""Online prediction learner: a GVF predicting discounted shoulder load by TD learning.

The paper's learner (the defaults of ``LearnerConfig``):

- Features ``x``: the shoulder's Present Position split into 32 bins (``bin = position // 32``),
  each split by motion direction (none / CCW / CW, from Present Speed with a deadband), as a
  one-hot index ``bin * 3 + direction``; plus one always-active bias unit at index
  ``n_bins * 3``. Length 97. Exactly two features are active on every tick.
- Cumulant ``tau``: the shoulder's Present Load magnitude (bits 0-9, 0-1023).
- Update (alpha = 0.1, gamma = 0.92, one per 50 ms tick)::

      w <- w + alpha * (tau_{t+1} + gamma * w.x_{t+1} - w.x_t) * x_t

Order within a tick (fixed; the trial table relies on it): on tick t the learner receives
``(x_t, tau_t)``; it first applies the update for the transition from t-1,
``delta = tau_t + gamma * w.x_t - w.x_{t-1}``, ``w += alpha * delta * x_{t-1}`` (only when
learning is on and an x_{t-1} exists in this episode), then reports ``p_t = w.x_t``. The
trial table logs p_t (``prediction``), tau_t (``cumulant``), x_t's active index
(``feature_index``/``feature_bin``/``feature_direction``) and whether the update ran
(``learning``), so ``recompute_predictions`` can rebuild every prediction from the table.
``reset_episode()`` forgets x_{t-1} (and eligibility traces); call it at every task start so
no update bridges two tasks. Traces are also cleared on any tick without an update, so a
table row with ``learning == False`` always starts a fresh chain of updates.

Extensions: TD(lambda) with accumulating or replacing traces, true online TD(lambda),
alpha normalised by the number of active features, and a Horde of one load GVF per joint.
The per-tick maths runs on Python floats in a list over the two active indices (faster than
numpy for two elements; see benchmarks/bench_learner.py); numpy is used for save/load.
"""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from xrm_teleop.config import check, check_limits, from_mapping, to_mapping
from xrm_teleop.durable import atomic_write
from xrm_teleop.errors import ConfigError, DataError
from xrm_teleop.predict.horde import GammaHorde, horde_path, read_horde
from xrm_teleop.signals import (
    CW_BIT,
    DIRECTION_CCW,
    DIRECTION_CW,
    DIRECTION_NONE,
    JOINTS,
    MAGNITUDE_MASK,
    Prediction,
    ServoReadings,
)

FORMAT_VERSION = 1
N_DIRECTIONS = 3  # DIRECTION_NONE, DIRECTION_CCW, DIRECTION_CW
N_ACTIVE = 2  # one-hot position/direction unit + bias unit
# Traces below this magnitude are dropped so TD(lambda) stays sparse; the weight change
# they would have caused (alpha * delta * 1e-12) is far below float resolution of w.
TRACE_CUTOFF = 1e-12

TraceType = Literal["accumulating", "replacing", "true_online"]
Scale = Literal["sum", "load"]


@dataclass
class LearnerConfig:
    """Prediction learner settings; defaults are the paper's.

    speed_deadband: Present Speed magnitudes (raw units, ~0.111 rpm each) at or below this
        count as "no motion". 8 units ~ 0.9 rpm, above the emulated servo's standstill jitter.
    prediction_scale: "sum" reports p = w.x (the discounted sum, as in the paper, whose
        feedback threshold 900 is on this scale); "load" reports (1 - gamma) * w.x, in load
        units 0-1023. Learning is identical either way.
    continual: learn in every task, not only the training task (the protocol reads this).
    per_joint: also learn one load GVF per joint (Horde); the primary stays ``joint``'s.
    gammas: also learn one ``joint``-load GVF per discount listed (a Horde over gamma,
        ``predict/horde.py``), read on the load scale as ``Prediction.per_gamma``; the tuned
        feedback task switches between them. Empty (the paper): none.
    """

    joint: str = "shoulder"
    n_bins: int = 32
    position_units: int = 1024  # Present Position range, 0-1023
    speed_deadband: int = 8
    alpha: float = 0.1
    gamma: float = 0.92
    lambda_: float = 0.0
    trace: TraceType = "accumulating"
    normalize_alpha: bool = False
    prediction_scale: Scale = "sum"
    continual: bool = False
    per_joint: bool = False
    gammas: tuple[float, ...] = ()

    def validate(self) -> None:
        check(self.joint in JOINTS, "joint", f"{self.joint!r} is not one of {', '.join(JOINTS)}")
        check(
            1 <= self.position_units <= 65536,
            "position_units",
            "must be 1-65536 (1024 for an AX-12)",
        )
        check(
            1 <= self.n_bins <= self.position_units,
            "n_bins",
            f"must be 1-{self.position_units} (position_units)",
        )
        check(0 <= self.speed_deadband <= 1023, "speed_deadband", "must be 0-1023 raw units")
        # beyond 1 the TD update overshoots on every tick (two active features) and the
        # weights run to inf/NaN within seconds: refused before anything is recorded
        check(
            np.isfinite(self.alpha) and 0.0 <= self.alpha <= 1.0, "alpha", "must be in [0, 1]"
        )
        check(0.0 <= self.gamma < 1.0, "gamma", "must be in [0, 1)")
        check(
            all(0.0 <= g < 1.0 for g in self.gammas) and len(set(self.gammas)) == len(self.gammas),
            "gammas",
            "each must be in [0, 1), each at most once",
        )
        check(len(self.gammas) <= 32, "gammas", "at most 32 discounts")
        check(0.0 <= self.lambda_ <= 1.0, "lambda_", "must be in [0, 1]")
        check(
            self.trace in ("accumulating", "replacing", "true_online"),
            "trace",
            "must be 'accumulating', 'replacing' or 'true_online'",
        )
        check(
            self.prediction_scale in ("sum", "load"), "prediction_scale", "must be 'sum' or 'load'"
        )
        check_limits(self)  # every number within its range (xrm_teleop/limits.py)

    @property
    def n_features(self) -> int:
        return self.n_bins * N_DIRECTIONS + 1

    @property
    def bias_index(self) -> int:
        return self.n_bins * N_DIRECTIONS

    @property
    def joints(self) -> tuple[str, ...]:
        """Joints with a GVF, in weight-row order."""
        return JOINTS if self.per_joint else (self.joint,)

    @property
    def step_size(self) -> float:
        """alpha actually applied per update (divided by active features if normalised)."""
        return self.alpha / N_ACTIVE if self.normalize_alpha else self.alpha

    @property
    def report_factor(self) -> float:
        """Multiplier from w.x to the reported prediction."""
        return 1.0 if self.prediction_scale == "sum" else 1.0 - self.gamma

    def layout(self) -> dict[str, Any]:
        """What the weight indices mean; saved weights must match this to be loaded."""
        return {
            "joints": list(self.joints),
            "n_bins": self.n_bins,
            "position_units": self.position_units,
            "speed_deadband": self.speed_deadband,
            "n_features": self.n_features,
            "index": "bin*3+direction (0 none, 1 CCW, 2 CW); bias at n_bins*3",
        }


def features(position_raw: int, speed_raw: int, cfg: LearnerConfig) -> tuple[int, int, int]:
    """Active one-hot feature ``(index, bin, direction)`` for one joint's raw readings.

    bin = position * n_bins // position_units (= position // 32 by default), clamped to range.
    direction from Present Speed: magnitude <= deadband -> none, bit 10 set -> CW, else CCW.
    """
    b = position_raw * cfg.n_bins // cfg.position_units
    if b < 0:
        b = 0
    elif b >= cfg.n_bins:
        b = cfg.n_bins - 1
    if (speed_raw & MAGNITUDE_MASK) <= cfg.speed_deadband:
        d = DIRECTION_NONE
    elif speed_raw & CW_BIT:
        d = DIRECTION_CW
    else:
        d = DIRECTION_CCW
    return b * N_DIRECTIONS + d, b, d


# --- TD kernels: one GVF's weights and update over (one-hot index, bias) feature pairs ---


class TD0:
    """The paper's linear TD(0) on binary features {index, bias}."""

    __slots__ = ("w", "alpha", "gamma", "bias")

    def __init__(self, w: list[float], alpha: float, gamma: float, bias: int) -> None:
        self.w, self.alpha, self.gamma, self.bias = w, alpha, gamma, bias

    def update(self, prev: int, idx: int, tau: float) -> None:
        """Transition x_{t-1}={prev, bias} -> x_t={idx, bias} with cumulant tau_t."""
        w = self.w
        b = self.bias
        wb = w[b]
        ad = self.alpha * (tau + self.gamma * (w[idx] + wb) - (w[prev] + wb))
        w[prev] += ad
        w[b] = wb + ad

    def reset(self) -> None:
        pass


class TDLambda:
    """Linear TD(lambda) with accumulating or replacing eligibility traces (sparse dict)."""

    __slots__ = ("w", "alpha", "gamma", "bias", "decay", "replacing", "z")

    def __init__(
        self, w: list[float], alpha: float, gamma: float, bias: int, lambda_: float, replacing: bool
    ) -> None:
        self.w, self.alpha, self.gamma, self.bias = w, alpha, gamma, bias
        self.decay = gamma * lambda_
        self.replacing = replacing
        self.z: dict[int, float] = {}

    def update(self, prev: int, idx: int, tau: float) -> None:
        w = self.w
        b = self.bias
        wb = w[b]
        delta = tau + self.gamma * (w[idx] + wb) - (w[prev] + wb)
        decay = self.decay
        z = {j: v * decay for j, v in self.z.items() if abs(v * decay) >= TRACE_CUTOFF}
        if self.replacing:
            z[prev] = 1.0
            z[b] = 1.0
        else:
            z[prev] = z.get(prev, 0.0) + 1.0
            z[b] = z.get(b, 0.0) + 1.0
        ad = self.alpha * delta
        for j, v in z.items():
            w[j] += ad * v
        self.z = z

    def reset(self) -> None:
        self.z = {}


class TrueOnlineTD:
    """True online TD(lambda) (van Seijen & Sutton) with dutch traces, sparse dict."""

    __slots__ = ("w", "alpha", "gamma", "bias", "decay", "z", "v_old")

    def __init__(
        self, w: list[float], alpha: float, gamma: float, bias: int, lambda_: float
    ) -> None:
        self.w, self.alpha, self.gamma, self.bias = w, alpha, gamma, bias
        self.decay = gamma * lambda_
        self.z: dict[int, float] = {}
        self.v_old = 0.0

    def update(self, prev: int, idx: int, tau: float) -> None:
        w = self.w
        b = self.bias
        wb = w[b]
        v = w[prev] + wb
        v_next = w[idx] + wb
        delta = tau + self.gamma * v_next - v
        old = self.z
        decay = self.decay
        coef = 1.0 - self.alpha * decay * (old.get(prev, 0.0) + old.get(b, 0.0))
        z = {j: u * decay for j, u in old.items() if abs(u * decay) >= TRACE_CUTOFF}
        z[prev] = z.get(prev, 0.0) + coef
        z[b] = z.get(b, 0.0) + coef
        ad = self.alpha * delta
        ac = self.alpha * (v - self.v_old)
        # w += a*delta*z + a*(V - V_old)*(z - x): at lambda = 0, z == x and this is TD(0) exactly.
        for j, u in z.items():
            xj = 1.0 if j in (prev, b) else 0.0
            w[j] += ad * u + ac * (u - xj)
        self.z = z
        self.v_old = v_next

    def reset(self) -> None:
        self.z = {}
        self.v_old = 0.0


Kernel = TD0 | TDLambda | TrueOnlineTD


def make_kernel(cfg: LearnerConfig, w: list[float]) -> Kernel:
    """The update rule for ``cfg`` over weight list ``w`` (TD0 when lambda is 0)."""
    a, g, b = cfg.step_size, cfg.gamma, cfg.bias_index
    if cfg.trace == "true_online":
        return TD0(w, a, g, b) if cfg.lambda_ == 0.0 else TrueOnlineTD(w, a, g, b, cfg.lambda_)
    if cfg.lambda_ == 0.0:
        return TD0(w, a, g, b)
    return TDLambda(w, a, g, b, cfg.lambda_, replacing=cfg.trace == "replacing")


# --- the learner stage ---


class Learner:
    """One GVF (or a Horde of per-joint GVFs) learning online from servo readings.

    A fresh learner starts with zero weights and ``learning = True``; a loaded one starts
    with ``learning = config.continual``. The protocol sets ``learning`` per task (or calls
    ``start_task``).
    """

    def __init__(
        self,
        config: LearnerConfig | None = None,
        weights: np.ndarray | None = None,
        horde_weights: np.ndarray | None = None,
    ):
        cfg = config if config is not None else LearnerConfig()
        cfg.validate()
        self.config = cfg
        n_gvf, n = len(cfg.joints), cfg.n_features
        if weights is None:
            rows = [[0.0] * n for _ in range(n_gvf)]
        else:
            arr = np.asarray(weights, dtype=np.float64).reshape(n_gvf, -1)
            if arr.shape != (n_gvf, n):
                raise ConfigError(
                    f"weights: shape {np.shape(weights)} does not fit {n_gvf} GVF(s) x {n} features"
                )
            rows = [list(map(float, r)) for r in arr]
        self._rows = rows
        self._kernels = [make_kernel(cfg, r) for r in rows]
        self._joint_idx = [JOINTS.index(j) for j in cfg.joints]
        self._primary = cfg.joints.index(cfg.joint)
        self._prev: list[int] = [-1] * n_gvf
        self._factor = cfg.report_factor
        self._bias = cfg.bias_index
        self.learning = True
        self.saved_metadata: dict[str, Any] = {}  # what load() read from the file
        self.horde = GammaHorde(cfg, horde_weights) if cfg.gammas else None

    # -- per tick --

    def step(self, readings: ServoReadings) -> Prediction:
        """Update for the transition from the previous tick (if learning), then predict."""
        cfg = self.config
        learn = self.learning
        bias = self._bias
        factor = self._factor
        # features() inlined (same arithmetic): this runs every tick for every GVF
        n_bins, units, deadband = cfg.n_bins, cfg.position_units, cfg.speed_deadband
        position, speed, load = readings.position, readings.speed, readings.load
        kernels, rows, prevs = self._kernels, self._rows, self._prev
        values = []
        prim = self._primary
        p_idx = p_bin = p_dir = p_pos = -1
        p_tau = 0.0
        updated = False
        for k, j in enumerate(self._joint_idx):
            b = position[j] * n_bins // units
            if b < 0:
                b = 0
            elif b >= n_bins:
                b = n_bins - 1
            s = speed[j]
            if (s & MAGNITUDE_MASK) <= deadband:
                d = DIRECTION_NONE
            elif s & CW_BIT:
                d = DIRECTION_CW
            else:
                d = DIRECTION_CCW
            idx = b * N_DIRECTIONS + d
            tau = float(load[j] & MAGNITUDE_MASK)
            prev = prevs[k]
            if learn and prev >= 0:
                kernels[k].update(prev, idx, tau)
                updated = True
            else:
                kernels[k].reset()  # the chain of updates broke: no trace crosses the gap
            prevs[k] = idx
            w = rows[k]
            values.append((w[idx] + w[bias]) * factor)
            if k == prim:
                p_idx, p_bin, p_dir, p_tau, p_pos = idx, b, d, tau, position[j]
        horde = self.horde
        per_gamma = () if horde is None else horde.step(p_idx, p_pos, p_tau, learn)
        # positional (field order of signals.Prediction): a third cheaper than keywords
        return Prediction(
            values[prim],  # value
            p_tau,  # cumulant
            p_idx,  # feature_index
            p_bin,  # feature_bin
            p_dir,  # feature_direction
            updated,  # learning
            tuple(values) if cfg.per_joint else (),  # per_joint
            self._joint_idx[prim],  # joint
            per_gamma,
        )

    def reset_episode(self) -> None:
        """Forget x_{t-1} and traces so the next update does not bridge two tasks."""
        self._prev = [-1] * len(self._prev)
        for kern in self._kernels:
            kern.reset()
        if self.horde is not None:
            self.horde.reset()

    def start_task(self, training: bool) -> None:
        """Task start: reset the episode; learn if this is the training task or continual."""
        self.reset_episode()
        self.learning = training or self.config.continual

    # -- weights --

    @property
    def weights(self) -> np.ndarray:
        """The primary GVF's weights, shape (n_features,) (a copy)."""
        return np.array(self._rows[self._primary], dtype=np.float64)

    @property
    def weights_per_joint(self) -> np.ndarray:
        """All GVFs' weights, shape (len(config.joints), n_features) (a copy)."""
        return np.array(self._rows, dtype=np.float64)

    def metadata(self) -> dict[str, Any]:
        """JSON-ready description of the learner, for weights files and trial metadata."""
        return learner_metadata(self.config)

    def npz_bytes(
        self,
        path: str | Path = "weights.npz",
        arrays: dict[str, np.ndarray] | None = None,
        **metadata: Any,
    ) -> bytes:
        """The ``.npz`` that ``save`` writes, as bytes (``path`` only names it in errors).

        ``arrays``: more learned state to keep in the same file (e.g. the reach tasks'
        learners, ``reach_*``); ``read_weights`` ignores them, ``read_arrays`` reads them.
        """
        meta = self.metadata()
        meta["extra"] = metadata
        try:
            text = json.dumps(meta, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise DataError(f"{path}: metadata is not JSON-serialisable: {exc}") from None
        named: dict[str, Any] = {"weights": self.weights_per_joint, "metadata": np.array(text)}
        clash = set(named) & set(arrays or {})
        if clash:
            raise ValueError(f"arrays: {', '.join(sorted(clash))} is the learner's own")
        named.update(arrays or {})
        out = io.BytesIO()
        np.savez(out, **named)
        return out.getvalue()

    def save(self, path: str | Path, **metadata: Any) -> Path:
        """Write weights and learner metadata (plus any JSON-able ``metadata``) to ``.npz``.

        Atomic (tmp file, fsync, rename): a SIGKILL mid-save leaves the previous file or the
        new one, never a torn one. Non-finite weights are refused (DataError): they would
        make every later prediction NaN.
        """
        path = Path(path)
        if not np.isfinite(self.weights_per_joint).all():
            raise DataError(f"{path}: the weights are not finite (NaN or inf); not saved")
        blob = self.npz_bytes(path, **metadata)
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, blob)
        if self.horde is not None:  # the GVFs at other gammas, beside it
            atomic_write(horde_path(path), self.horde.npz_bytes())
        return path

    @classmethod
    def load(cls, path: str | Path, config: LearnerConfig | None = None) -> Learner:
        """Load saved weights. With ``config``, its feature layout must match the file's
        (ConfigError otherwise); without, the saved settings are used."""
        weights, meta = read_weights(path)
        try:
            saved = config_from_metadata(meta)
        except DataError as exc:
            raise DataError(f"{path}: {exc}") from None
        if config is None:
            config = saved
        else:
            check_layout(saved, config, str(path))
        if config.per_joint != saved.per_joint:
            raise ConfigError(
                f"{path}: per_joint: file has {'a GVF per joint' if saved.per_joint else 'one GVF'}"
                f" but the config asks for {'a GVF per joint' if config.per_joint else 'one'};"
                " set learner.per_joint to match or retrain"
            )
        horde = None
        if config.gammas:  # the Horde over gamma is saved beside the weights
            horde = read_horde(horde_path(path), config.gammas, config.n_features)
        learner = cls(config, weights, horde)
        learner.learning = config.continual
        learner.saved_metadata = meta
        return learner


# --- metadata and weights files ---


def learner_metadata(cfg: LearnerConfig) -> dict[str, Any]:
    """Flat JSON-ready metadata; ``lambda`` is also given under that plain name."""
    meta = to_mapping(cfg)
    meta["lambda"] = cfg.lambda_
    meta["version"] = FORMAT_VERSION
    meta["layout"] = cfg.layout()
    return meta


def config_from_metadata(meta: dict[str, Any], base: LearnerConfig | None = None) -> LearnerConfig:
    """A LearnerConfig from saved or trial metadata; missing keys keep ``base``'s values."""
    values = to_mapping(base if base is not None else LearnerConfig())
    values.update({k: v for k, v in meta.items() if k in values})
    if "lambda" in meta and "lambda_" not in meta:
        values["lambda_"] = meta["lambda"]
    try:
        return from_mapping(LearnerConfig, values)
    except ConfigError as exc:
        raise DataError(f"learner metadata is invalid: {exc}") from None


def check_layout(saved: LearnerConfig, wanted: LearnerConfig, where: str) -> None:
    """Raise ConfigError naming the first feature-layout field that differs."""
    for name in ("joint", "n_bins", "position_units", "speed_deadband"):
        a, b = getattr(saved, name), getattr(wanted, name)
        if a != b:
            raise ConfigError(
                f"{where}: {name}: weights were learned with {name}={a!r} but the learner is"
                f" configured with {b!r}; set learner.{name} = {a!r} or retrain"
            )


# The arrays a weights file holds, and the most each may be: read from the .npy headers
# before anything is loaded, so a hostile file (a "zip bomb" declaring an array of 1e12
# elements, a complex or object dtype) is refused without allocating it.
_NPZ_MEMBERS = ("weights.npy", "metadata.npy")
# More learned state a session keeps in its weights file (``npz_bytes(arrays=...)``): members
# named with one of these prefixes, real floats, at most this many values each.
EXTRA_ARRAY_PREFIXES = ("reach_",)
MAX_EXTRA_VALUES = 1 << 16
MAX_FEATURES = 65536 * N_DIRECTIONS + 1  # the largest layout LearnerConfig allows
MAX_METADATA_CHARS = 1 << 20  # the metadata JSON is ~1 kB; room for callers' extra data


def _array_header(zf: zipfile.ZipFile, name: str) -> tuple[tuple[int, ...], np.dtype, int]:
    """(shape, dtype, declared uncompressed size) of member ``name``, from its header only."""
    info = zf.getinfo(name)
    with zf.open(info) as fh:
        version = np.lib.format.read_magic(fh)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(fh)
        elif version == (2, 0):
            shape, _, dtype = np.lib.format.read_array_header_2_0(fh)
        else:
            raise ValueError(f"{name}: .npy format version {version} is not one numpy.savez writes")
    return tuple(shape), dtype, info.file_size


def _check_npz_headers(path: Path, damaged: str) -> None:
    """DataError naming ``path`` unless it holds the two arrays ``Learner.save`` writes (and
    at most a session's extra learned arrays, ``EXTRA_ARRAY_PREFIXES``), of sane shapes and
    real dtypes."""
    try:
        with zipfile.ZipFile(path) as zf:
            names = sorted(zf.namelist())
            extra = [n for n in names if n not in _NPZ_MEMBERS]
            if not set(_NPZ_MEMBERS) <= set(names) or not all(
                n.startswith(EXTRA_ARRAY_PREFIXES) and n.endswith(".npy") for n in extra
            ):
                raise DataError(
                    f"{path}: not a learner weights file (it holds {', '.join(names) or 'nothing'}"
                    f", not {' and '.join(_NPZ_MEMBERS)}){damaged}"
                )
            w_shape, w_dtype, w_bytes = _array_header(zf, "weights.npy")
            m_shape, m_dtype, m_bytes = _array_header(zf, "metadata.npy")
            for name in extra:
                shape, dtype, size = _array_header(zf, name)
                values = int(np.prod(shape)) if shape else 1
                if dtype.kind != "f" or dtype.itemsize > 8 or values > MAX_EXTRA_VALUES:
                    raise DataError(
                        f"{path}: {name} is a {dtype} array of shape {shape}, not the learned "
                        f"state a session saves{damaged}"
                    )
                if size > values * dtype.itemsize + 4096:
                    raise DataError(f"{path}: {name} declares {size} bytes for shape {shape}")
    except DataError:
        raise
    except (ValueError, OSError, EOFError, zipfile.BadZipFile, KeyError, TypeError) as exc:
        reason = "empty file" if path.stat().st_size == 0 else " ".join(str(exc).split())
        raise DataError(f"{path}: not a learner weights file ({reason}){damaged}") from None
    if w_dtype.kind != "f" or w_dtype.itemsize > 8:
        raise DataError(f"{path}: weights are {w_dtype} numbers, not real floats{damaged}")
    if (
        len(w_shape) != 2
        or not 1 <= w_shape[0] <= len(JOINTS)
        or not 1 <= w_shape[1] <= MAX_FEATURES
    ):
        raise DataError(
            f"{path}: weights array of shape {w_shape}: a learner has 1-{len(JOINTS)} rows of "
            f"at most {MAX_FEATURES} features{damaged}"
        )
    if w_bytes > w_shape[0] * w_shape[1] * w_dtype.itemsize + 4096:
        raise DataError(f"{path}: weights array declares {w_bytes} bytes for shape {w_shape}")
    if m_dtype.kind != "U" or m_shape != () or m_dtype.itemsize > 4 * MAX_METADATA_CHARS:
        raise DataError(
            f"{path}: metadata is a {m_dtype} array of shape {m_shape}, not one JSON text"
            f"{damaged}"
        )
    if m_bytes > m_dtype.itemsize + 4096:
        raise DataError(f"{path}: metadata array declares {m_bytes} bytes")


def read_weights(path: str | Path) -> tuple[np.ndarray, dict[str, Any]]:
    """Weights array (n_gvf, n_features) and metadata from a ``.npz`` written by ``save``.

    Anything else (missing, not a regular file, empty, torn, not an npz, arrays of another
    shape or dtype than ``save`` writes, metadata of the wrong shape, joints that do not exist,
    non-finite weights) is a DataError naming the file and what to do. The array headers
    are checked before anything is loaded: a hostile file cannot make this allocate more
    than the largest real weights file.
    """
    from xrm_teleop.reading import MAX_WEIGHTS_BYTES, check_regular

    path = Path(path)
    damaged = (
        "; it is damaged: re-run the training task, or pass --weights with another session's"
        " weights.npz"
    )
    try:
        check_regular(path, "weights", MAX_WEIGHTS_BYTES, DataError)
    except DataError as exc:
        if not path.exists():
            raise DataError(f"{path}: weights file not found; run the training task first") from exc
        raise DataError(f"{exc}{damaged}") from None
    _check_npz_headers(path, damaged)
    try:
        with np.load(path, allow_pickle=False) as data:
            weights = np.array(data["weights"], dtype=np.float64)
            meta = json.loads(str(data["metadata"]))
    except (KeyError, ValueError, OSError, EOFError, zipfile.BadZipFile, TypeError) as exc:
        reason = " ".join(str(exc).split())  # one line, whatever numpy says
        raise DataError(f"{path}: not a learner weights file ({reason}){damaged}") from None
    except RecursionError:
        raise DataError(f"{path}: weights metadata is nested too deeply{damaged}") from None
    if not isinstance(meta, dict):
        raise DataError(f"{path}: weights metadata is not a JSON object{damaged}")
    version = meta.get("version")
    if version != FORMAT_VERSION:
        raise DataError(f"{path}: weights format version {version!r}, expected {FORMAT_VERSION}")
    layout = meta.get("layout", {})
    if not isinstance(layout, dict) or not isinstance(layout.get("joints", ()), list | tuple):
        raise DataError(f"{path}: weights metadata 'layout' is malformed{damaged}")
    joints = list(layout.get("joints", ()))
    unknown = [j for j in joints if j not in JOINTS]
    if unknown or len(set(joints)) != len(joints):
        raise DataError(
            f"{path}: weights are for joints {joints!r}; the arm's joints are "
            f"{', '.join(JOINTS)}, each once{damaged}"
        )
    n_gvf, n = len(joints), layout.get("n_features")
    if weights.shape != (n_gvf, n):
        raise DataError(
            f"{path}: weights shape {weights.shape} does not match its layout {n_gvf}x{n}"
        )
    if not np.isfinite(weights).all():
        raise DataError(f"{path}: the weights are not finite (NaN or inf){damaged}")
    extra = meta.get("extra", {})
    if not isinstance(extra, dict):
        raise DataError(f"{path}: weights metadata 'extra' is not a JSON object{damaged}")
    try:
        saved = config_from_metadata(meta)
    except DataError as exc:
        raise DataError(f"{path}: {exc}") from None
    if tuple(joints) != saved.joints or n != saved.n_features:
        raise DataError(
            f"{path}: weights layout ({n_gvf} x {n}, joints {joints}) is not the one its "
            f"settings give ({len(saved.joints)} x {saved.n_features}, joints "
            f"{list(saved.joints)}){damaged}"
        )
    return weights, meta


def read_arrays(path: str | Path, prefix: str) -> dict[str, np.ndarray]:
    """The arrays named ``prefix*`` that a weights file carries besides the learner's (empty
    if it has none); DataError naming the file if it cannot be read. ``read_weights``'
    checks run first, so a hostile file is refused before anything is loaded."""
    path = Path(path)
    read_weights(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: np.array(data[k]) for k in data.files if k.startswith(prefix)}
    except FileNotFoundError:
        raise DataError(f"{path}: weights file not found") from None
    except (KeyError, ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
        raise DataError(f"{path}: not a learner weights file ({exc})") from None


# --- recomputing from a trial table ---


def episode_starts(columns: dict[str, np.ndarray]) -> np.ndarray:
    """True on the first row and wherever the ``task`` column changes."""
    n = len(next(iter(columns.values()))) if columns else 0
    starts = np.zeros(n, dtype=bool)
    if n:
        starts[0] = True
        if "task" in columns:
            task = np.asarray(columns["task"])
            starts[1:] |= task[1:] != task[:-1]
    return starts


def run_table(
    columns: dict[str, np.ndarray],
    cfg: LearnerConfig,
    weights0: np.ndarray | None = None,
    learn: Sequence[bool] | np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Replay the primary GVF over trial-table columns; returns (predictions, final weights).

    Features come from ``{joint}_position`` / ``{joint}_speed``, the cumulant from
    ``{joint}_load``. ``learn[t]`` says whether the update for t-1 -> t runs on row t
    (default: the logged ``learning`` column); it never runs across an episode start.
    """
    cfg.validate()
    j = cfg.joint
    try:
        pos = np.asarray(columns[f"{j}_position"]).tolist()
        spd = np.asarray(columns[f"{j}_speed"]).tolist()
        load = np.asarray(columns[f"{j}_load"]).tolist()
        mask = np.asarray(columns["learning"] if learn is None else learn, dtype=bool)
    except KeyError as exc:
        raise DataError(f"trial table has no column {exc}; cannot recompute predictions") from None
    n = len(pos)
    if len(mask) != n:
        raise DataError(f"learn mask has {len(mask)} rows, the table {n}")
    mask = (mask & ~episode_starts(columns) if "task" in columns else mask).tolist()
    if n:
        mask[0] = False
    w0 = np.zeros(cfg.n_features) if weights0 is None else np.asarray(weights0, dtype=np.float64)
    if w0.shape != (cfg.n_features,):
        raise ConfigError(
            f"weights0: shape {w0.shape}, expected ({cfg.n_features},) for this layout"
        )
    w = w0.tolist()
    kern = make_kernel(cfg, w)
    bias, factor = cfg.bias_index, cfg.report_factor
    out = np.empty(n, dtype=np.float64)
    prev = -1
    for t in range(n):
        idx = features(pos[t], spd[t], cfg)[0]
        if mask[t]:
            kern.update(prev, idx, float(load[t] & MAGNITUDE_MASK))
        else:
            kern.reset()
        prev = idx
        out[t] = (w[idx] + w[bias]) * factor
    return out, np.array(w)


def recompute_predictions(
    columns: dict[str, np.ndarray], weights0: np.ndarray | None, cfg: LearnerConfig
) -> np.ndarray:
    """Every tick's p_t rebuilt from the trial table and the weights at its start."""
    return run_table(columns, cfg, weights0)[0]
