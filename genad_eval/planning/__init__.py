"""Planning metrics: L2 and collision rate of the planned ego path, in every published convention.

Written from the specification in docs/evaluation.md ("Keys", "Protocols", "Frames", "Quirks"); no upstream
code. The package, one job per module:

* :mod:`~genad_eval.planning.settings` — :class:`PlanningSettings`, the presets ``GENAD``, ``VAD``, ``UNIAD``,
  ``BEVPLANNER``, ``STRICT`` (``PRESETS``), the time base (``NUM_STEPS``, ``HORIZONS``, from the shards' schema)
  and the obstacle category lists;
* :mod:`~genad_eval.planning.aggregate` — per-step L2 and indicators → ``at`` / ``upto`` / ``any`` keys;
* :mod:`~genad_eval.planning.geometry` — native axes of each rasteriser, box headings, box corners;
* :mod:`~genad_eval.planning.rasterisers` — the reference rasterisers per upstream convention (ego footprint
  cells, obstacle raster, boundary raster) and their rounding rules;
* :mod:`~genad_eval.planning.inputs` — the per-sample inputs batched over samples (plans, GT paths, obstacles,
  road boundaries);
* :mod:`~genad_eval.planning.candidates` — broad phase: candidate (footprint, shape) pairs;
* :mod:`~genad_eval.planning.footprints` — the batched ego footprints;
* :mod:`~genad_eval.planning.hits` — footprint hits on grid patches and exactly;
* :mod:`~genad_eval.planning.engine` — :func:`score_planning` → :class:`PlanningScores` (the per-sample,
  per-step breakdown, raw and masked indicators), :func:`evaluate_planning` → the metric dict,
  :func:`evaluate_planning_many` → those of several settings, the inputs gathered once.

Choices where the specification is silent (documented here, stated in the report)
-------------------------------------------------------------------------------
* The specification does not say how the footprint's index axes relate to the raster's image axes (signs,
  transposition); the footprint and the obstacle raster are made physically consistent (the same cells are
  compared). The per-method rounding of the obstacle vertices (VAD's half-cell shift to the right and
  backwards, UniAD's to the right and forwards, BEV-Planner's truncation) is reproduced as stated, and the
  footprint's translation is truncated along the native axes (towards −right/−forward for VAD/UniAD,
  −forward/−left for BEV-Planner). Whether the upstream code mirrors one of the two against the other is
  worth a check by running it on synthetic inputs. Arithmetic is float64 (upstream: float32 trajectories).
* cv2 fill of integer vertices includes the polygon's edges (checked); the ego footprint lattice is the set of
  cell centres in the closed box.
* BEV-Planner keeps VAD's clamping of footprint cells; its raster is indexed (col, row) = (forward, left).
* With ``future_annotations`` obstacles a step whose keyframe has no annotations (``future_boxes[k] is None``)
  is invalid like a step without ego future: the sample is not ``full_future``; under ``all`` it is masked.
* ``strict`` uses the same box size and placement (4.084 m × 1.85 m, centre 0.5 m ahead of the LiDAR origin)
  and masks GT collisions; its boundary map is the shards' patch (x ∈ [−35, 36], y ∈ [−20, 20] m, ego).
"""
from __future__ import annotations

from genad_eval.planning.aggregate import (aggregate, any_step, at_step, l2_at, l2_errors, l2_upto,
                                           masked_indicators, upto_steps)
from genad_eval.planning.engine import (PlanningScores, evaluate_planning, evaluate_planning_many,
                                        score_planning)
from genad_eval.planning.geometry import (NativeFrame, box_corners_2d, displacement_headings, native_frame,
                                          path_yaw_headings)
from genad_eval.planning.rasterisers import (boundary_raster, ego_footprint_cells, footprint_lattice,
                                             obstacle_raster)
from genad_eval.planning.settings import (ALL_AGENT_CATEGORIES, BEVPLANNER, GENAD, HORIZONS, NUM_STEPS, PRESETS,
                                          STRICT, UNIAD, VAD, VAD_CATEGORY_INDICES, VEHICLE_CLASSES,
                                          PlanningSettings, categories_of_classes, horizon_steps,
                                          vad_obstacle_categories)

__all__ = [
    "ALL_AGENT_CATEGORIES", "BEVPLANNER", "GENAD", "HORIZONS", "NUM_STEPS", "PRESETS", "STRICT", "UNIAD", "VAD",
    "VAD_CATEGORY_INDICES", "VEHICLE_CLASSES", "NativeFrame", "PlanningScores", "PlanningSettings", "aggregate",
    "any_step", "at_step", "boundary_raster", "box_corners_2d", "categories_of_classes", "displacement_headings",
    "ego_footprint_cells", "evaluate_planning", "evaluate_planning_many", "footprint_lattice", "horizon_steps",
    "l2_at", "l2_errors", "l2_upto", "masked_indicators", "native_frame", "obstacle_raster", "path_yaw_headings",
    "score_planning", "upto_steps", "vad_obstacle_categories",
]
