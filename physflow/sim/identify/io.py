"""The identified model as a file: ``SimParams`` plus topology and per-spring stiffness (.npz).

``IdentifiedModel`` is what ``identify`` returns. ``builder()`` rebuilds a ``SpringMassBuilder``
with the fitted per-spring Y (and, optionally, the controllers of the identification), so the
simulator and the deformable MPC (``GrippedRope``, ``DeformableExecutor``) use it as it is:

    twin = IdentifiedModel.load("rope_twin.npz")
    executor = DeformableExecutor(twin.finalize("cpu"), flow, params=twin.params)
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from physflow.sim.builder import SpringMassBuilder
from physflow.sim.params import SimParams

__all__ = ["IdentifiedModel", "IDENTIFIED_FORMAT_VERSION", "IdentifiedFormatError"]

IDENTIFIED_FORMAT_VERSION = 1
_ARRAYS = ("rest_positions", "mass", "particle_object", "spring_indices", "spring_rest_length",
           "spring_log_stiffness", "controller_positions", "attach_controller", "attach_particle")
_OPTIONAL_ARRAYS = ("pinned",)  # files written before pins existed have none: nothing is pinned


class IdentifiedFormatError(ValueError):
    """An identified-model file is missing a key or holds an inconsistent array (named in the message)."""


@dataclass
class IdentifiedModel:
    """A fitted spring-mass object.

    Attributes:
        params: the fitted ``SimParams`` (dashpot, drag, contact, dt, substeps, ...).
        rest_positions: (N, 3) [m]; mass: (N,) [kg]; particle_object: (N,) int object ids.
        spring_indices: (S, 2) int; spring_rest_length: (S,) [m]; spring_log_stiffness: (S,) log Y [N].
        controller_positions: (C, 3) [m] controllers of the identification (may be empty).
        attach_controller, attach_particle: (A,) the controller and particle of each attachment.
        fitted: the fitted globals by name (stage 1, and stage 2's contact scalars).
        info: free-form numbers and histories (losses per iteration, seconds per stage), JSON-able.
        pinned: (N,) bool, the particles that hold their position (None: none).
    """

    params: SimParams
    rest_positions: np.ndarray
    mass: np.ndarray
    particle_object: np.ndarray
    spring_indices: np.ndarray
    spring_rest_length: np.ndarray
    spring_log_stiffness: np.ndarray
    controller_positions: np.ndarray
    attach_controller: np.ndarray
    attach_particle: np.ndarray
    fitted: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)
    pinned: np.ndarray | None = None

    def __post_init__(self):
        self.rest_positions = np.asarray(self.rest_positions, dtype=np.float64).reshape(-1, 3)
        N = len(self.rest_positions)
        self.mass = np.asarray(self.mass, dtype=np.float64)
        self.particle_object = np.asarray(self.particle_object, dtype=np.int32)
        self.spring_indices = np.asarray(self.spring_indices, dtype=np.int64).reshape(-1, 2)
        self.spring_rest_length = np.asarray(self.spring_rest_length, dtype=np.float64)
        self.spring_log_stiffness = np.asarray(self.spring_log_stiffness, dtype=np.float64)
        self.controller_positions = np.asarray(self.controller_positions, dtype=np.float64).reshape(-1, 3)
        self.attach_controller = np.asarray(self.attach_controller, dtype=np.int64).ravel()
        self.attach_particle = np.asarray(self.attach_particle, dtype=np.int64).ravel()
        self.pinned = np.zeros(N, bool) if self.pinned is None else np.asarray(self.pinned)
        S = len(self.spring_indices)
        checks = [
            ("mass", self.mass.shape == (N,), f"({N},)"),
            ("pinned", self.pinned.shape == (N,) and self.pinned.dtype == np.bool_, f"({N},) bool"),
            ("particle_object", self.particle_object.shape == (N,), f"({N},)"),
            ("spring_rest_length", self.spring_rest_length.shape == (S,), f"({S},)"),
            ("spring_log_stiffness", self.spring_log_stiffness.shape == (S,) and
             np.isfinite(self.spring_log_stiffness).all(), f"({S},) finite"),
            ("spring_indices", S == 0 or (self.spring_indices.min() >= 0 and self.spring_indices.max() < N),
             f"indices in [0, {N})"),
            ("attach_particle", self.attach_particle.shape == self.attach_controller.shape and
             (self.attach_particle.size == 0 or (self.attach_particle.min() >= 0 and self.attach_particle.max() < N)),
             f"same shape as attach_controller, indices in [0, {N})"),
            ("attach_controller", self.attach_controller.size == 0 or
             (self.attach_controller.min() >= 0 and self.attach_controller.max() < len(self.controller_positions)),
             f"indices in [0, {len(self.controller_positions)})"),
        ]
        for name, ok, rule in checks:
            if not ok:
                raise IdentifiedFormatError(f"IdentifiedModel.{name}: expected {rule}")

    # -- conversions -----------------------------------------------------------------------------
    @classmethod
    def from_model(cls, model, *, log_stiffness=None, fitted=None, info=None) -> "IdentifiedModel":
        """From a ``SpringMassModel`` (world 0), optionally with other per-spring log Y."""
        host = model.host_arrays()
        ctrl = model.control()
        cap = model.attach_capacity
        ap = ctrl.attach_particle.numpy()[: model.controller_count * cap].reshape(-1, cap)
        cs, ks = np.nonzero(ap >= 0)
        return cls(params=model.params, rest_positions=model.rest_positions,
                   mass=host["particle_mass"], pinned=host["particle_pinned"],
                   particle_object=host["particle_object"],
                   spring_indices=host["spring_indices"], spring_rest_length=host["spring_rest_length"],
                   spring_log_stiffness=host["spring_log_stiffness"] if log_stiffness is None else log_stiffness,
                   controller_positions=model.controller_q.numpy()[: model.controller_count],
                   attach_controller=cs, attach_particle=ap[cs, ks], fitted=dict(fitted or {}), info=dict(info or {}))

    @property
    def stiffness(self) -> np.ndarray:
        """Per-spring Y [N], (S,)."""
        return np.exp(self.spring_log_stiffness)

    def builder(self, *, controllers: bool = True) -> SpringMassBuilder:
        """A ``SpringMassBuilder`` of the fitted object (and, with ``controllers``, its controllers)."""
        b = SpringMassBuilder()
        for object_id in np.unique(self.particle_object):
            sel = np.flatnonzero(self.particle_object == object_id)
            if not np.array_equal(sel, np.arange(sel[0], sel[-1] + 1)):
                raise IdentifiedFormatError("IdentifiedModel.particle_object: each object's particles must be "
                                            "contiguous")
            b.add_particles(self.rest_positions[sel], mass=self.mass[sel], object_id=int(object_id),
                            pinned=self.pinned[sel])
        for (i, j), rest, y in zip(self.spring_indices, self.spring_rest_length, self.stiffness):
            b.add_spring(int(i), int(j), stiffness=float(y), rest_length=float(rest))
        if controllers:
            for c, pos in enumerate(self.controller_positions):
                b.add_controller(pos)
                ids = self.attach_particle[self.attach_controller == c]
                if ids.size:
                    b.attach_controller(c, ids)
        return b

    def finalize(self, device: str = "cpu", *, world_count: int = 1, controllers: bool = False,
                 requires_grad: bool = False):
        """The fitted ``SpringMassModel`` (without the identification's controllers by default)."""
        return self.builder(controllers=controllers).finalize(device, world_count=world_count, params=self.params,
                                                              requires_grad=requires_grad)

    # -- file ------------------------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> Path:
        """Write ``path`` (.npz) atomically (a temp file renamed into place)."""
        from physflow.files import write_npz_atomic

        meta = {"params": dataclasses.asdict(self.params), "fitted": self.fitted, "info": self.info}
        arrays = {name: getattr(self, name) for name in (*_ARRAYS, *_OPTIONAL_ARRAYS)}
        arrays["format_version"] = np.int64(IDENTIFIED_FORMAT_VERSION)
        arrays["meta_json"] = np.str_(json.dumps(meta, default=_json_default))
        return write_npz_atomic(path, arrays)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "IdentifiedModel":
        """Read a file written by ``save``; raises ``IdentifiedFormatError`` naming the bad key."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"IdentifiedModel.load: no file {path}")
        with np.load(path, allow_pickle=False) as data:
            missing = [k for k in (*_ARRAYS, "format_version", "meta_json") if k not in data.files]
            if missing:
                raise IdentifiedFormatError(f"{path}: missing keys {missing}")
            version = int(data["format_version"])
            if version != IDENTIFIED_FORMAT_VERSION:
                raise IdentifiedFormatError(f"{path}: format_version {version}, this physflow reads "
                                            f"{IDENTIFIED_FORMAT_VERSION}")
            arrays = {k: data[k] for k in (*_ARRAYS, *_OPTIONAL_ARRAYS) if k in data.files}
            meta = json.loads(str(data["meta_json"]))
        p = dict(meta["params"])
        p["gravity"] = tuple(p["gravity"])
        try:
            params = SimParams(**p)
        except (TypeError, ValueError) as err:
            raise IdentifiedFormatError(f"{path}: params: {err}") from None
        try:
            return cls(params=params, fitted=meta.get("fitted", {}), info=meta.get("info", {}), **arrays)
        except IdentifiedFormatError as err:
            raise IdentifiedFormatError(f"{path}: {err}") from None


def _json_default(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    raise TypeError(f"not JSON-serialisable: {type(value).__name__}")
