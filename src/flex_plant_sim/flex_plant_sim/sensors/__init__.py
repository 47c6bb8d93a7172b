"""What a real arm measures: the sensor model (:mod:`.model`) and its numba kernel
(:mod:`.kernels`), ROS-free.

Everything public is re-exported here: ``from flex_plant_sim.sensors import SensorModel``.
"""

from .model import (  # noqa: F401
    CHANNEL_UNITS,
    KIND_ACCEL1,
    KIND_ACCEL2,
    KIND_LINEAR,
    SHIPPED,
    AccelerometerSet,
    EncoderSet,
    SensorConfig,
    SensorError,
    SensorModel,
    StrainGaugeSet,
    load_sensors,
    sensors_from_dict,
    shipped_sensor_file,
    tip_normal_accelerations,
)

__all__ = ["CHANNEL_UNITS", "AccelerometerSet", "EncoderSet", "SensorConfig", "SensorError",
           "SHIPPED", "SensorModel", "StrainGaugeSet", "load_sensors", "sensors_from_dict",
           "shipped_sensor_file", "tip_normal_accelerations"]
