"""The method side of the correspondence benchmark: the demo it is given and the matching of
query points (:func:`sparsedff.pipeline.fit_features` and :func:`sparsedff.pipeline.apply_features`
from cached raw features do the rest). Never reads ground truth.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from sparsedff.bench.corr_tasks import CorrTask
from sparsedff.model import FieldModel
from sparsedff.scene.geometry import PointCloud

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


def match(model: FieldModel, target_cloud: PointCloud, target_features: npt.NDArray[np.float32], queries: FloatArray,
          device: Any = "cpu") -> IntArray:
    """Index into ``target_cloud`` of the point whose feature is nearest to the source field's
    feature at each (Q, 3) query (:func:`sparsedff.pipeline.correspondence_index`: the
    evaluation reads the matched point's view and pixel), on ``device``."""
    from sparsedff.pipeline import correspondence_index

    return correspondence_index(model, target_features, queries, device=device)


_HAND: Any = None


def demo_pose(task: CorrTask) -> Any:
    """A plausible demo hand pose for the task's source (only stored by ``fit``): the palm at
    :meth:`CorrTask.palm_world`, facing the object (palm normal −y toward the object's axis),
    fingers up, joints at the hand's default."""
    global _HAND
    from sparsedff.hand import shadow_hand
    from sparsedff.hand.pose import HandPose

    if _HAND is None:
        _HAND = shadow_hand()
    palm = task.palm_world()
    centre = np.array([*task.source.xy, palm[2]])
    toward = centre - palm
    toward = toward / n if (n := np.linalg.norm(toward)) > 1e-6 else np.array([0.0, 1.0, 0.0])
    y = -toward
    z = np.array([0.0, 0.0, 1.0])
    x = np.cross(y, z)
    R = np.stack([x, y, z], axis=1)
    return HandPose.from_arrays(_HAND, palm, R, _HAND.default_q())
