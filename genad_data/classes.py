"""The one place for nuScenes class names, attributes, visibility levels, sensor channels and map classes."""
from __future__ import annotations

from typing import Final

#: The 23 nuScenes categories in the order of the released ``category.json`` (VAD's type id indexes it).
CATEGORIES: Final[tuple[str, ...]] = (
    "human.pedestrian.adult",
    "human.pedestrian.child",
    "human.pedestrian.wheelchair",
    "human.pedestrian.stroller",
    "human.pedestrian.personal_mobility",
    "human.pedestrian.police_officer",
    "human.pedestrian.construction_worker",
    "animal",
    "vehicle.car",
    "vehicle.motorcycle",
    "vehicle.bicycle",
    "vehicle.bus.bendy",
    "vehicle.bus.rigid",
    "vehicle.truck",
    "vehicle.construction",
    "vehicle.emergency.ambulance",
    "vehicle.emergency.police",
    "vehicle.trailer",
    "movable_object.barrier",
    "movable_object.trafficcone",
    "movable_object.pushable_pullable",
    "movable_object.debris",
    "static_object.bicycle_rack",
)

CATEGORY_DESCRIPTIONS: Final[dict[str, str]] = {
    "human.pedestrian.adult": "Adult subcategory.",
    "human.pedestrian.child": "Child subcategory.",
    "human.pedestrian.wheelchair": "Wheelchairs. If a person is in the wheelchair, include in the annotation.",
    "human.pedestrian.stroller": "Strollers. If a person is in the stroller, include in the annotation.",
    "human.pedestrian.personal_mobility": "A small electric or self-propelled vehicle, e.g. skateboard, segway, scooter.",
    "human.pedestrian.police_officer": "Police officer.",
    "human.pedestrian.construction_worker": "Construction worker.",
    "animal": "All animals, e.g. cats, rats, dogs, deer, birds.",
    "vehicle.car": "Vehicle designed primarily for personal use, e.g. sedans, hatch-backs, wagons, vans, SUVs.",
    "vehicle.motorcycle": "Gasoline or electric powered 2-wheeled vehicle designed to move rapidly.",
    "vehicle.bicycle": "Human or electric powered 2-wheeled vehicle designed to travel at lower speeds.",
    "vehicle.bus.bendy": "Bendy bus subcategory. Annotate each section of the bendy bus individually.",
    "vehicle.bus.rigid": "Rigid bus subcategory.",
    "vehicle.truck": "Vehicles primarily designed to haul cargo including pick-ups, lorrys, trucks and semi-tractors.",
    "vehicle.construction": "Vehicles primarily designed for construction. Typically very slow moving or stationary.",
    "vehicle.emergency.ambulance": "All types of ambulances.",
    "vehicle.emergency.police": "All types of police vehicles including police bicycles and motorcycles.",
    "vehicle.trailer": "Any vehicle trailer, both for trucks, cars and bikes.",
    "movable_object.barrier": "Temporary road barrier placed in the scene in order to redirect traffic.",
    "movable_object.trafficcone": "All types of traffic cone.",
    "movable_object.pushable_pullable": "Objects that a pedestrian may push or pull, e.g. dolleys, wheel barrows, garbage bins.",
    "movable_object.debris": "Movable object that is left on the driveable surface, e.g. tree branch, full trash bag.",
    "static_object.bicycle_rack": "Area or device intended to park or secure the bicycles in a row.",
}

#: The 10 detection classes in the order of mmdet3d / VAD (label id = index).
DETECTION_CLASSES: Final[tuple[str, ...]] = (
    "car", "truck", "construction_vehicle", "bus", "trailer",
    "barrier", "motorcycle", "bicycle", "pedestrian", "traffic_cone",
)

#: nuScenes category → detection class (the devkit's ``category_to_detection_name``); others map to None.
CATEGORY_TO_DETECTION: Final[dict[str, str]] = {
    "movable_object.barrier": "barrier",
    "vehicle.bicycle": "bicycle",
    "vehicle.bus.bendy": "bus",
    "vehicle.bus.rigid": "bus",
    "vehicle.car": "car",
    "vehicle.construction": "construction_vehicle",
    "vehicle.motorcycle": "motorcycle",
    "human.pedestrian.adult": "pedestrian",
    "human.pedestrian.child": "pedestrian",
    "human.pedestrian.construction_worker": "pedestrian",
    "human.pedestrian.police_officer": "pedestrian",
    "movable_object.trafficcone": "traffic_cone",
    "vehicle.trailer": "trailer",
    "vehicle.truck": "truck",
}


def detection_class(category: str) -> str | None:
    """The detection class of a nuScenes category, or None if the category is not evaluated."""
    return CATEGORY_TO_DETECTION.get(category)


#: The 8 nuScenes attributes with their descriptions.
ATTRIBUTES: Final[dict[str, str]] = {
    "vehicle.moving": "Vehicle is moving.",
    "vehicle.stopped": "Vehicle, with a driver/rider in/on it, is currently stationary but has an intent to move.",
    "vehicle.parked": "Vehicle is stationary (usually for longer duration) with no immediate intent to move.",
    "cycle.with_rider": "There is a rider on the bicycle or motorcycle.",
    "cycle.without_rider": "There is NO rider on the bicycle or motorcycle.",
    "pedestrian.sitting_lying_down": "The human is sitting or lying down.",
    "pedestrian.standing": "The human is standing.",
    "pedestrian.moving": "The human is moving.",
}

#: nuScenes visibility levels: token → (level, description). Visibility is the visible fraction of the
#: annotation over all 6 camera images.
VISIBILITY_LEVELS: Final[dict[str, tuple[str, str]]] = {
    "1": ("v0-40", "visibility of whole object is between 0 and 40%"),
    "2": ("v40-60", "visibility of whole object is between 40 and 60%"),
    "3": ("v60-80", "visibility of whole object is between 60 and 80%"),
    "4": ("v80-100", "visibility of whole object is between 80 and 100%"),
}


def visibility_token(visible_fraction: float) -> str:
    """The nuScenes visibility token ("1".."4") of a visible fraction in [0, 1]."""
    if visible_fraction < 0.4:
        return "1"
    if visible_fraction < 0.6:
        return "2"
    if visible_fraction < 0.8:
        return "3"
    return "4"


#: The 6 cameras in VAD order (the image order of every batch).
CAMERA_CHANNELS: Final[tuple[str, ...]] = (
    "CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT",
)
LIDAR_CHANNEL: Final[str] = "LIDAR_TOP"
RADAR_CHANNELS: Final[tuple[str, ...]] = (
    "RADAR_FRONT", "RADAR_FRONT_LEFT", "RADAR_FRONT_RIGHT", "RADAR_BACK_LEFT", "RADAR_BACK_RIGHT",
)

#: The four nuScenes locations (the only names the devkit's NuScenesMap accepts).
LOCATIONS: Final[tuple[str, ...]] = (
    "boston-seaport", "singapore-onenorth", "singapore-hollandvillage", "singapore-queenstown",
)

#: Vector-map classes (this order gives the class id).
MAP_CLASSES: Final[tuple[str, ...]] = ("divider", "ped_crossing", "boundary")
