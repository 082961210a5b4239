"""Box attribute from speed, the rule shared by the synthetic annotations and the result writer."""
import math

# Speeds at or above this (m/s) count as moving. Synthetic agents are either still (0 m/s) or move
# at >= 0.8 m/s, so the devkit's finite-difference velocity always lands on the same side.
MOVING_SPEED = 0.4

_MOVING = {'pedestrian': 'pedestrian.moving', 'bicycle': 'cycle.with_rider',
           'motorcycle': 'cycle.with_rider'}
_STILL = {'pedestrian': 'pedestrian.standing', 'bicycle': 'cycle.without_rider',
          'motorcycle': 'cycle.without_rider'}
_VEHICLES = ('car', 'truck', 'bus', 'trailer', 'construction_vehicle')


def attribute_from_speed(detection_name: str, speed: float) -> str:
    """nuScenes attribute name for a box of ``detection_name`` moving at ``speed`` m/s.

    Vehicles: 'vehicle.moving' / 'vehicle.parked'; pedestrians: 'pedestrian.moving' /
    'pedestrian.standing'; cycles: 'cycle.with_rider' / 'cycle.without_rider'; barrier and
    traffic_cone have no attribute (''). A non-finite speed counts as still.
    """
    moving = math.isfinite(speed) and speed >= MOVING_SPEED
    if detection_name in _VEHICLES:
        return 'vehicle.moving' if moving else 'vehicle.parked'
    if detection_name in _MOVING:
        return _MOVING[detection_name] if moving else _STILL[detection_name]
    if detection_name in ('barrier', 'traffic_cone'):
        return ''
    raise ValueError(f'unknown detection class {detection_name!r}')
