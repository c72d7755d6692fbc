"""The measured data: poses, heights and distances, in the internal units (pure types, no files).

:class:`Measurements` holds a campaign's poses (joints, the measured TCP and plate orientation, or named
plate targets) with the :class:`Heights` and :class:`Distances` measured with them or alone. Every part of
pkmcal that uses measurements (identification, simulation, planning, Monte-Carlo) works on these types; the
files that hold them are read and written by :mod:`pkmcal.io.measurements` (``docs/formats.md``,
``docs/measurement-types.md``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from pkmcal.errors import PkmcalError
from pkmcal.params import FloatArray, ParameterLayout

__all__ = ["Distances", "Heights", "Measurements", "combine_measurements", "observation_name"]


@dataclass(frozen=True)
class Measurements:
    """Measured poses (internal units).

    Attributes
    ----------
    q : ndarray, shape (N, n)
        Joint values in the joints' internal units (rad for revolute joints, mm for prismatic ones).
    position : ndarray, shape (N, 3)
        Measured TCP (mm), base frame.
    rotvec : ndarray, shape (N, 3) or None
        Measured plate rotation vector (rad), base frame; ``None`` for position-only data.
    source : str
        Where they came from (file name), for messages.
    labels : tuple of str, optional
        Name of each pose in messages and reports: the ``pose`` column where the file has one, else the
        1-based data row (the header is row 0 for this count: the first pose is ``"1"``).
    target_pose : ndarray of int, shape (M,), optional
        For target measurements: the pose (index into ``q``) of each measured target; ``position`` is then
        ``None``.
    target_names : tuple of str, length M
    target_position : ndarray, shape (M, 3)
        Measured target positions (mm).
    heights : Heights, optional
        Heights measured with the poses (or alone: then ``q`` has shape (0, n) and ``position`` is
        ``None``).
    distances : Distances, optional
        Distances measured with the poses (or alone).

    Notes
    -----
    The *observations* of a set of measurements are its poses (each with its points and orientation),
    then its heights, then its distances, in that order (:attr:`n_observations`,
    :attr:`observation_labels`, :meth:`select`): the units the outlier search and the validation folds
    count, keep or leave out.
    """

    q: FloatArray
    position: FloatArray | None
    rotvec: FloatArray | None
    source: str = "measurements"
    labels: tuple[str, ...] = ()
    target_pose: np.ndarray | None = None
    target_names: tuple[str, ...] = ()
    target_position: FloatArray | None = None
    heights: Heights | None = None
    distances: Distances | None = None

    def __post_init__(self) -> None:
        if not self.labels:
            object.__setattr__(self, "labels", tuple(str(k + 1) for k in range(self.q.shape[0])))
        if len(self.labels) != self.q.shape[0]:
            raise PkmcalError(f"{self.source}: {len(self.labels)} pose labels for {self.q.shape[0]} poses")
        n = self.q.shape[1] if self.q.ndim == 2 else None
        for part in (self.heights, self.distances):
            if part is None:
                continue
            nj = (part.q if isinstance(part, Heights) else part.q_a).shape[1]
            if n is not None and nj != n:
                raise PkmcalError(
                    f"{part.source}: {nj} joints per row, but the poses of {self.source} have {n}"
                )

    @property
    def n_heights(self) -> int:
        """Number of heights (0 without)."""
        return 0 if self.heights is None else self.heights.count

    @property
    def n_distances(self) -> int:
        """Number of distances (0 without)."""
        return 0 if self.distances is None else self.distances.count

    @property
    def n_observations(self) -> int:
        """Poses, then heights, then distances: the observations (see the class notes)."""
        return self.n_poses + self.n_heights + self.n_distances

    @property
    def observation_labels(self) -> tuple[str, ...]:
        """Name of each observation in messages and reports: the pose labels as they are, then
        ``"height <label>"`` and ``"distance <label>"`` (:func:`observation_name`); shape
        (n_observations,)."""
        out = list(self.labels)
        if self.heights is not None:
            out += [observation_name("height", lab) for lab in self.heights.labels]
        if self.distances is not None:
            out += [observation_name("distance", lab) for lab in self.distances.labels]
        return tuple(out)

    @property
    def sources(self) -> str:
        """The files of every observation type, for messages (``"poses.csv, heights.csv"``)."""
        names = [self.source] if self.n_poses or (self.heights is None and self.distances is None) else []
        names += [part.source for part in (self.heights, self.distances) if part is not None]
        return ", ".join(names)

    def select(self, observations: np.ndarray) -> Measurements:
        """The observations ``observations`` (indices into poses, then heights, then distances)."""
        idx = np.asarray(observations, dtype=int).reshape(-1)
        n, h = self.n_poses, self.n_heights
        poses = self.subset(idx[idx < n])
        heights = None if self.heights is None else self.heights.subset(idx[(idx >= n) & (idx < n + h)] - n)
        distances = None if self.distances is None else self.distances.subset(idx[idx >= n + h] - n - h)
        return replace(poses, heights=heights, distances=distances)

    @property
    def n_poses(self) -> int:
        """Number of poses."""
        return int(self.q.shape[0])

    @property
    def position_only(self) -> bool:
        """True when the plate orientation was not measured."""
        return self.rotvec is None

    @property
    def has_targets(self) -> bool:
        """True for measurements of named targets (``pose,target,...`` files)."""
        return self.target_pose is not None

    def subset(self, poses: np.ndarray) -> Measurements:
        """The measurements of the poses ``poses`` (indices), with their labels and targets; the heights
        and distances are kept whole (:meth:`select` chooses among every observation)."""
        idx = np.asarray(poses, dtype=int)
        keep_t: np.ndarray | None = None
        remap = -np.ones(self.n_poses, dtype=int)
        remap[idx] = np.arange(idx.size)
        if self.target_pose is not None:
            keep_t = np.nonzero(remap[self.target_pose] >= 0)[0]
        return Measurements(
            q=self.q[idx],
            position=None if self.position is None else self.position[idx],
            rotvec=None if self.rotvec is None else self.rotvec[idx],
            source=self.source,
            labels=tuple(self.labels[i] for i in idx),
            target_pose=None
            if keep_t is None or self.target_pose is None
            else remap[self.target_pose[keep_t]],
            target_names=() if keep_t is None else tuple(self.target_names[i] for i in keep_t),
            target_position=None
            if keep_t is None or self.target_position is None
            else self.target_position[keep_t],
            heights=self.heights,
            distances=self.distances,
        )


def _check_labels(labels: tuple[str, ...], count: int, source: str, what: str) -> tuple[str, ...]:
    """Default labels ``"1" .. "count"``, or ``labels`` checked: one per row, unique, not empty."""
    if not labels:
        return tuple(str(k + 1) for k in range(count))
    if len(labels) != count:
        raise PkmcalError(f"{source}: {len(labels)} labels for {count} {what}")
    seen: dict[str, int] = {}
    for k, lab in enumerate(labels):
        if not lab:
            raise PkmcalError(f"{source}: the label of {what} {k + 1} is empty")
        if lab in seen:
            raise PkmcalError(f"{source}: label {lab!r} is used by {what} {seen[lab] + 1} and {k + 1}")
        seen[lab] = k
    return tuple(labels)


def _joint_array(q: Any, source: str, what: str) -> FloatArray:
    arr = np.asarray(q, dtype=float)
    if arr.ndim != 2:
        raise PkmcalError(f"{source}: {what} must have shape (N, n joints), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        k = int(np.argmax(~np.all(np.isfinite(arr), axis=1)))
        raise PkmcalError(f"{source}: {what} of row {k + 1} are not finite")
    return arr


@dataclass(frozen=True)
class Heights:
    """Measured heights: the TCP touched a surface at joints ``q``, whose height there is ``z``.

    One observation per row (a bed probe's trigger point, a dial indicator's zero): the TCP's base-frame
    ``z`` equals the surface's height at the TCP's ``x, y``. Without a bed model the surface is exactly
    ``z`` (a flat, level bed); with ``bed="plane"`` it is ``z`` plus the identified bed plane
    (:mod:`pkmcal.identification.problem`, ``docs/measurement-types.md``).

    Attributes
    ----------
    q : ndarray, shape (H, n)
        Joints in the joints' internal units (rad for revolute joints, mm for prismatic ones).
    z : ndarray, shape (H,)
        Height of the surface where the TCP touched it (mm, base frame): 0 for the bed, or the probe's
        trigger offset.
    labels : tuple of str, length H
        Name of each height: the ``pose`` column where the file has one, else ``"1" .. "H"`` (the
        first data row is ``"1"``). Unique.
    source : str
        Where they came from (file name), for messages.
    """

    q: FloatArray
    z: FloatArray
    labels: tuple[str, ...] = ()
    source: str = "heights"

    def __post_init__(self) -> None:
        q = _joint_array(self.q, self.source, "height joints")
        z = np.asarray(self.z, dtype=float)
        if z.shape != (q.shape[0],):
            raise PkmcalError(f"{self.source}: heights z must have shape ({q.shape[0]},), got {z.shape}")
        if not np.all(np.isfinite(z)):
            k = int(np.argmax(~np.isfinite(z)))
            raise PkmcalError(f"{self.source}: height {k + 1} is not finite ({float(z[k])!r})")
        object.__setattr__(self, "q", q)
        object.__setattr__(self, "z", z)
        object.__setattr__(self, "labels", _check_labels(self.labels, q.shape[0], self.source, "height"))

    @property
    def count(self) -> int:
        """Number of heights."""
        return int(self.q.shape[0])

    def subset(self, rows: np.ndarray) -> Heights:
        """The heights ``rows`` (indices), with their labels."""
        idx = np.asarray(rows, dtype=int).reshape(-1)
        return Heights(
            q=self.q[idx].reshape(idx.size, self.q.shape[1]),
            z=self.z[idx],
            labels=tuple(self.labels[i] for i in idx),
            source=self.source,
        )


@dataclass(frozen=True)
class Distances:
    """Measured distances: the TCP at joints ``q_a`` and at joints ``q_b`` are ``distance`` apart.

    One observation per row (a ballbar, or calipers on a printed object): ``|TCP(q_a) - TCP(q_b)|``.

    Attributes
    ----------
    q_a, q_b : ndarray, shape (D, n)
        Joints of the two ends in the joints' internal units (rad, mm); never identical.
    distance : ndarray, shape (D,)
        Measured distance (mm), positive.
    labels : tuple of str, length D
        Name of each distance: the ``pose`` column where the file has one, else ``"1" .. "D"``. Unique.
    source : str
        Where they came from (file name), for messages.
    """

    q_a: FloatArray
    q_b: FloatArray
    distance: FloatArray
    labels: tuple[str, ...] = ()
    source: str = "distances"

    def __post_init__(self) -> None:
        qa = _joint_array(self.q_a, self.source, "distance joints q_a")
        qb = _joint_array(self.q_b, self.source, "distance joints q_b")
        if qa.shape != qb.shape:
            raise PkmcalError(f"{self.source}: q_a {qa.shape} and q_b {qb.shape} must have the same shape")
        d = np.asarray(self.distance, dtype=float)
        if d.shape != (qa.shape[0],):
            raise PkmcalError(f"{self.source}: distances must have shape ({qa.shape[0]},), got {d.shape}")
        bad = np.nonzero(~(np.isfinite(d) & (d > 0)))[0]
        if bad.size:
            k = int(bad[0])
            raise PkmcalError(
                f"{self.source}: distance {k + 1} is {float(d[k])!r}; a distance must be > 0 mm"
            )
        same = np.nonzero(np.all(qa == qb, axis=1))[0]
        if same.size:
            raise PkmcalError(
                f"{self.source}: distance {int(same[0]) + 1} has identical joints at both ends; the two ends "
                "of a distance must be different poses"
            )
        object.__setattr__(self, "q_a", qa)
        object.__setattr__(self, "q_b", qb)
        object.__setattr__(self, "distance", d)
        object.__setattr__(self, "labels", _check_labels(self.labels, qa.shape[0], self.source, "distance"))

    @property
    def count(self) -> int:
        """Number of distances."""
        return int(self.q_a.shape[0])

    def subset(self, rows: np.ndarray) -> Distances:
        """The distances ``rows`` (indices), with their labels."""
        idx = np.asarray(rows, dtype=int).reshape(-1)
        n = self.q_a.shape[1]
        return Distances(
            q_a=self.q_a[idx].reshape(idx.size, n),
            q_b=self.q_b[idx].reshape(idx.size, n),
            distance=self.distance[idx],
            labels=tuple(self.labels[i] for i in idx),
            source=self.source,
        )


def observation_name(kind: str, label: str) -> str:
    """``"<kind> <label>"`` (``kind``: ``"height"`` or ``"distance"``), or the label alone when it already
    says its kind (``"height0"``, ``"distance 9"``: not ``"height height0"``)."""
    return label if label.lower().startswith(kind) else f"{kind} {label}"


def combine_measurements(
    poses: Measurements | None = None,
    heights: Heights | None = None,
    distances: Distances | None = None,
    joints: ParameterLayout | None = None,
) -> Measurements:
    """One set of measurements from any mix of poses, heights and distances (at least one).

    ``joints`` (the robot's joints) gives the number of joints when there are no poses; without it, that
    of the heights or distances.

    Raises
    ------
    PkmcalError
        When nothing is given, or the parts have different numbers of joints.
    """
    if poses is None and heights is None and distances is None:
        raise PkmcalError("no measurements: give poses, heights or distances (at least one)")
    if poses is not None:
        if poses.heights is not None or poses.distances is not None:
            raise PkmcalError(f"{poses.source}: these poses already hold heights or distances")
        return replace(poses, heights=heights, distances=distances)
    if joints is not None:
        n = len(joints.names)
    elif heights is not None:
        n = heights.q.shape[1]
    else:
        assert distances is not None
        n = distances.q_a.shape[1]
    return Measurements(
        q=np.zeros((0, n)), position=None, rotvec=None, source="(none)", heights=heights, distances=distances
    )
