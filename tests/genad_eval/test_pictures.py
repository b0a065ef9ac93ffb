"""Prediction pictures: the plan is drawn where its ego-frame positions fall, the panel has the cameras' height."""
import numpy as np

from genad_data.shards.reader import Shards
from genad_data.shards.show import BEV_X_M, BEV_Y_M, PX_PER_M
from genad_eval.pictures import PLAN_COLOR, VIEW_X_M, VIEW_Y_M, prediction_bev, prediction_picture
from genad_eval.predictions import SamplePrediction


def test_the_plan_is_drawn_at_its_ego_frame_position(tiny_shards):
    kf = next(Shards.open(tiny_shards).records(split="val"))
    plan = np.array([[2.0, 0.0], [4.0, 5.0], [6.0, 10.0], [8.0, 15.0], [10.0, 18.0], [12.0, 20.0]])
    image = prediction_bev(kf, SamplePrediction(plan=plan, agents=None, map=None))
    assert image.shape == (int((VIEW_X_M[1] - VIEW_X_M[0]) * PX_PER_M), int((VIEW_Y_M[1] - VIEW_Y_M[0]) * PX_PER_M), 3)
    # the crop's pixel of ego (x, y): row (VIEW_X_M[1] - x)·PX_PER_M, column (VIEW_Y_M[1] - y)·PX_PER_M
    row, col = int(round((VIEW_X_M[1] - 12.0) * PX_PER_M)), int(round((VIEW_Y_M[1] - 20.0) * PX_PER_M))
    assert tuple(image[row, col]) == PLAN_COLOR
    assert BEV_X_M[0] <= VIEW_X_M[0] and VIEW_X_M[1] <= BEV_X_M[1] and BEV_Y_M[0] <= VIEW_Y_M[0]
    picture = prediction_picture(kf, SamplePrediction(plan=plan, agents=None, map=None))
    assert picture.shape[0] == 2 * 480 * int(kf.cam_height[0]) // int(kf.cam_width[0])
