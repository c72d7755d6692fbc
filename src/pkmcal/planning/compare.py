"""A calibration against the measurement plan its data came from (``pkmcal identify --plan``).

The plan (``pkmcal plan``'s summary) predicts the TCP error left after compensation at its poses, and the
calibration's covariance predicts the same quantity at the poses measured
(:func:`pkmcal.identification.calibration.calibration_workspace_error`). :func:`compare_with_plan` puts the
two side by side (:class:`pkmcal.identification.result.PlanComparison`) and says, as
:class:`~pkmcal.identification.result.CalibrationWarning`\\ s, when the measurements are not the plan's (other
poses, another count, another kind of measurement) or when the calibration predicts an accuracy more than
:data:`WORSE_BY` times worse than the plan's. Pure: the plan summary is given as its record
(:class:`pkmcal.planning.summary.PlanSummary`).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from pkmcal.data import Measurements
from pkmcal.errors import PkmcalError
from pkmcal.identification.calibration import Calibration, calibration_workspace_error
from pkmcal.identification.result import CalibrationRecord, CalibrationWarning, PlanComparison
from pkmcal.params import FloatArray
from pkmcal.planning.summary import PlanSummary

#: Largest distance (joints' display units, deg or mm, Euclidean over the joints) between a measured pose
#: and the planned one it stands for: the plan CSV carries 17 significant digits and a robot reports its
#: joints to about 1e-3 deg or mm, so a larger difference is another pose.
JOINT_TOLERANCE = 0.05
#: The calibration's predicted TCP RMS may exceed the plan's by this factor before it is reported.
WORSE_BY = 1.5


def _planned_joints(plan: PlanSummary, source: str, n_joints: int) -> FloatArray | None:
    """The planned joints (display units) with the included ones, shape (P, n_q), or ``None`` when the
    summary holds none (written before they were recorded)."""
    if plan.joints is None:
        return None
    blocks = [b for b in (plan.included_joints, plan.joints) if b is not None and b.size]
    for b in blocks:
        if b.shape[1] != n_joints:
            raise PkmcalError(f"{source}: joints must be rows of {n_joints} numbers (the robot's joints)")
    return np.concatenate(blocks) if blocks else np.zeros((0, n_joints))


def _measured_kind(rec: CalibrationRecord) -> str:
    """What the calibration measured, in the plan's words."""
    m = rec.measurement
    if m.measured == "targets":
        return "targets"
    if m.measured == "tcp":
        return "positions" if m.position_only else "full"
    return "heights" if m.n_heights else "none"


def _largest_mismatch(
    planned: FloatArray, measured: FloatArray, labels: tuple[str, ...], n_included: int
) -> tuple[float, str]:
    """Largest distance from a pose of either set to the nearest pose of the other (order-free), and which
    pose it is, in words."""
    if planned.shape[0] == 0 or measured.shape[0] == 0:
        return math.inf, "one of the two sets is empty"
    d = np.linalg.norm(planned[:, None, :] - measured[None, :, :], axis=-1)
    to_measured, to_planned = d.min(axis=1), d.min(axis=0)
    if to_planned.max() >= to_measured.max():
        k = int(np.argmax(to_planned))
        name = labels[k] if k < len(labels) else str(k + 1)
        return float(to_planned[k]), f"measured pose {name} is not a planned one"
    k = int(np.argmax(to_measured))
    what = (
        f"included pose {k + 1}"
        if k < n_included
        else f"planned pose {k - n_included + 1} (CSV row {k - n_included + 2})"
    )
    return float(to_measured[k]), f"{what} was not measured"


def compare_with_plan(
    calibration: Calibration,
    measurements: Measurements,
    plan: PlanSummary,
    source: str,
) -> tuple[PlanComparison, list[CalibrationWarning]]:
    """The plan's prediction beside the calibration's, and the warnings.

    Parameters
    ----------
    calibration : Calibration
        The identified robot, with its record (``pkmcal identify``).
    measurements : Measurements
        What it was identified from: the poses (heights for a plan of heights) are compared with the plan's.
    plan : PlanSummary
        The plan summary (``plan.json`` read by :func:`pkmcal.io.plan_file.read_plan`); its joints are
        compared when it holds them (a version before they were recorded holds none).
    source : str
        The plan file, for messages.

    Returns
    -------
    comparison : PlanComparison
    warnings : list of CalibrationWarning
        ``plan-measure-differs``, ``plan-poses-differ``, ``plan-accuracy-worse`` (and
        ``plan-not-compared`` when the calibration's own prediction cannot be computed).

    Raises
    ------
    PkmcalError
        Naming ``source``, for a summary of another robot's joints.
    """
    rec = calibration.record
    if rec is None:
        raise PkmcalError("compare_with_plan needs the calibration's record (identify makes it)")
    measure = plan.measure
    poses = plan.all_poses
    joints = calibration.robot_model.joints
    unit = joints.display_units[0] if len(set(joints.display_units)) == 1 else "display units"
    planned = _planned_joints(plan, source, joints.size)
    warnings: list[CalibrationWarning] = []
    got = _measured_kind(rec)
    if got != measure:
        warnings.append(
            CalibrationWarning(
                "plan-measure-differs",
                f"the plan {source} measures {measure}, these data are {got}: its prediction is not for them",
            )
        )
    if measure == "heights" and measurements.heights is not None:
        q_meas, labels = measurements.heights.q, measurements.heights.labels
    else:
        q_meas, labels = measurements.q, measurements.labels
    shown = q_meas * joints.display_scale()
    n_meas = int(shown.shape[0])
    mismatch = None
    match: bool | None = None
    if n_meas != poses:
        match = False
        warnings.append(
            CalibrationWarning(
                "plan-poses-differ",
                f"{n_meas} poses measured, the plan {source} has {poses}: its prediction is for its poses; "
                "measure the plan's poses, or plan again with --include for the ones measured",
            )
        )
    if planned is not None:
        n_included = 0 if plan.included_joints is None else int(plan.included_joints.shape[0])
        mismatch, which = _largest_mismatch(planned, shown, tuple(labels), n_included)
        if match is None:
            match = mismatch <= JOINT_TOLERANCE
            if not match:
                warnings.append(
                    CalibrationWarning(
                        "plan-poses-differ",
                        f"the measured poses are not the plan's ({source}): {which}, {mismatch:.3g} {unit} "
                        f"from the nearest pose of the other set (tolerance {JOINT_TOLERANCE:g} {unit}); "
                        "the plan's prediction is for its poses",
                    )
                )
    comparison = PlanComparison(
        file=source,
        measure=measure,
        poses=poses,
        sigma_mm=plan.sigma_mm,
        sigma_deg=plan.sigma_deg,
        predicted_tcp_rms_mm=plan.predicted.tcp_rms_mm,
        predicted_tcp_max_mm=plan.predicted.tcp_max_mm,
        predicted_tool_rms_mm=plan.predicted.per_tool[0].rms_mm,
        predicted_tool_max_mm=plan.predicted.per_tool[0].max_mm,
        achieved_tcp_rms_mm=None,
        achieved_tcp_max_mm=None,
        poses_match=match,
        joint_mismatch=None if mismatch is None or not math.isfinite(mismatch) else mismatch,
        joint_unit=unit,
        joint_tolerance=JOINT_TOLERANCE,
    )
    try:
        after = calibration_workspace_error(calibration).after_sd_mm
    except PkmcalError as exc:
        warnings.append(
            CalibrationWarning(
                "plan-not-compared",
                f"the calibration's predicted TCP accuracy could not be computed ({exc}): it cannot be "
                f"compared with the plan {source}",
            )
        )
        return comparison, warnings
    rms = float(np.sqrt(np.mean(after**2)))
    comparison = replace(comparison, achieved_tcp_rms_mm=rms, achieved_tcp_max_mm=float(np.max(after)))
    ratio = comparison.ratio
    if ratio is not None and ratio > WORSE_BY:
        noise = ""
        if not (
            math.isclose(rec.sigma.mm, comparison.sigma_mm)
            and math.isclose(rec.sigma.deg, comparison.sigma_deg)
        ):
            noise = (
                f"; the plan assumed a noise of {comparison.sigma_mm:g} mm / {comparison.sigma_deg:g} deg, "
                f"identify was given {rec.sigma.mm:g} mm / {rec.sigma.deg:g} deg"
            )
        warnings.append(
            CalibrationWarning(
                "plan-accuracy-worse",
                f"the calibration predicts {rms:.3g} mm RMS after compensation (measured tool), {ratio:.3g} "
                f"times the {comparison.predicted_tool_rms_mm:.3g} mm the plan {source} predicted{noise}: "
                "check that the planned poses were measured and no data were left out",
            )
        )
    return comparison, warnings
