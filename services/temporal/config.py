"""Parameters of the temporal stage (paper section 3.6): the List Viterbi window, the predictions, tracks."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from services.validation import check_fields, from_mapping, need, to_mapping


@dataclass(frozen=True)
class TemporalConfig:
    """The trellis, the predictions and the tracks of the temporal configurations.

    Attributes
    ----------
    window : int
        Frames the List Viterbi keeps back pointers for (the paper's 50); a frame's smoothed answer is
        the best trajectory's node there when the frame is about to leave the window.
    n_best : int
        Trajectories kept (the paper's N = 500).
    predictions : int
        Predictions per person and frame (the paper's K = 200), with the ``-pred`` configurations.
    transition_weight : float
        Factor on the motion model's log-probabilities (Eq. 10) against the verification's
        log-likelihoods (Eq. 2): 1 is the paper's product of probabilities. Chosen on training
        sequences (``posetrellis bench temporal --sweep-weight``), never on the benchmark.
    hypothesis_angle_std_deg : float
        Error of a hypothesis's angles, degrees: the change between two hypotheses is the true change
        (Eq. 10) plus both their errors (:func:`services.temporal.trellis.between_hypotheses`).
        Chosen on training sequences.
    hypothesis_angle_std_by_dof_deg : tuple of 13 floats or None
        Error of a hypothesis's angles per pose component (the order of
        :data:`services.body.model.POSE_NAMES`), degrees; replaces ``hypothesis_angle_std_deg`` when
        given (None: that one value for every angle). The default is three times the error measured on
        three ``train`` sequences with the default library (the root-mean-square angle error of each
        person-frame's verified hypothesis closest to the truth, :func:`services.temporal.diagnose.closest_errors`;
        the factor chosen on the same sequences among 1, 2, 3 and 4, docs/temporal.md). The components
        differ tenfold (a torso's bend is seen well, an upper arm's twist hardly at all), so one value for
        all of them charges the unseen ones' jitter as motion and the trellis follows the smoothest
        trajectory, not the images.
    hypothesis_root_std_m : float
        Error of a hypothesis's root, metres.
    body_frame_root : bool
        Take the root's horizontal change in the body's frame (forward, left;
        :meth:`services.temporal.motion.MotionModel.body_frame_log_ratio`) instead of Eq. 10's
        isotropic one: people walk forwards, so a trajectory of poses turned by 180 degrees moves
        backwards. Beyond the paper; chosen on training sequences.
    transition_floor : float or None
        Lower bound on a transition's log-probability (after the weight), nats: a robust floor, so that
        one detection far from every other cannot end a trajectory by itself; None: no floor.
    max_gap_frames : int
        Frames a track survives without its person being found (about a second at 20 fps).
    root_measurement_std : float
        The root Kalman filter's measurement noise on a trajectory's roots, metres (about the root
        error of single-frame recovery); its process noise is the motion model's, fitted on the
        training clips.
    detection_root_std_m : float
        Error of the pre-processing's root of a person (metres; 7 cm on ``station12``): a prediction's
        root is drawn from the Kalman filter updated with it (:func:`services.temporal.sampling.predict`).
    check_collisions : bool
        Drop self-colliding predictions (:func:`services.temporal.predict.predict_poses`).
    """

    _config_prefix: ClassVar[str] = "temporal"

    window: int = 50
    n_best: int = 500
    predictions: int = 200
    transition_weight: float = 1.0
    hypothesis_angle_std_deg: float = 10.0
    hypothesis_angle_std_by_dof_deg: tuple[float, ...] | None = (
        84.0,
        16.0,
        7.0,
        132.0,
        117.0,
        196.0,
        160.0,
        131.0,
        122.0,
        200.0,
        182.0,
        16.0,
        60.0,
    )
    hypothesis_root_std_m: float = 0.04
    body_frame_root: bool = True
    transition_floor: float | None = None
    max_gap_frames: int = 20
    root_measurement_std: float = 0.04
    detection_root_std_m: float = 0.07
    check_collisions: bool = True

    def __post_init__(self) -> None:
        check_fields(self)
        need(self, self.window >= 2, "window", "an integer of at least 2")
        need(self, self.n_best >= 1, "n_best", "a positive integer")
        need(self, self.predictions >= 0, "predictions", "a non-negative integer")
        need(self, self.transition_weight > 0, "transition_weight", "positive")
        need(self, self.hypothesis_angle_std_deg >= 0, "hypothesis_angle_std_deg", "non-negative")
        v = self.hypothesis_angle_std_by_dof_deg
        need(
            self,
            v is None or (len(v) == 13 and all(np.isfinite(x) and x >= 0 for x in v)),
            "hypothesis_angle_std_by_dof_deg",
            "13 non-negative numbers (degrees, one per pose component) or null",
        )
        need(self, self.hypothesis_root_std_m >= 0, "hypothesis_root_std_m", "non-negative")
        need(self, self.detection_root_std_m > 0, "detection_root_std_m", "positive")
        need(self, self.max_gap_frames >= 0, "max_gap_frames", "a non-negative integer")
        need(self, self.root_measurement_std > 0, "root_measurement_std", "positive")

    def to_dict(self) -> dict[str, Any]:
        return to_mapping(self)

    @classmethod
    def from_dict(cls, d: Any) -> TemporalConfig:
        return from_mapping(cls, d)
