"""ROS 2 message types as Cyclone DDS types, written from ROS 2's ``.msg`` definitions.

ROS 2 (``rmw_fastrtps_cpp`` and ``rmw_cyclonedds_cpp`` alike) maps a message ``pkg/msg/T`` to the DDS
type ``pkg::msg::dds_::T_`` with the ``.msg`` file's fields in order, and a topic ``/x`` to the DDS topic
``rt/x``. A ROS 2 system on either middleware therefore reads and writes these types as its own. Each class names its ROS
type in ``ROS_NAME``; the field order is the wire format, so it must follow the ``.msg`` file exactly.

(No ``from __future__ import annotations`` here: Cyclone DDS reads the field types at run time.)
"""

from dataclasses import dataclass, field

from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import byte, float64, int32, sequence, uint32


def dds_type_name(ros_name: str) -> str:
    """``pkg/msg/T`` → ``pkg::msg::dds_::T_`` (the name ROS 2 gives the type on DDS)."""
    package, kind, name = ros_name.split("/")
    return f"{package}::{kind}::dds_::{name}_"


def dds_topic_name(topic: str) -> str:
    """``/x/y`` → ``rt/x/y`` (the name ROS 2 gives a topic on DDS)."""
    return "rt/" + topic.lstrip("/")


@dataclass
class Time(IdlStruct, typename=dds_type_name("builtin_interfaces/msg/Time")):
    """builtin_interfaces/msg/Time"""

    ROS_NAME = "builtin_interfaces/msg/Time"
    sec: int32 = 0
    nanosec: uint32 = 0

    @classmethod
    def of_seconds(cls, seconds: float) -> "Time":
        """A stamp of ``seconds`` since the epoch (whole seconds and nanoseconds)."""
        whole = int(seconds // 1)
        return cls(sec=whole, nanosec=min(999_999_999, int(round((seconds - whole) * 1e9))))

    def seconds(self) -> float:
        """The stamp in seconds."""
        return self.sec + self.nanosec * 1e-9


@dataclass
class Header(IdlStruct, typename=dds_type_name("std_msgs/msg/Header")):
    """std_msgs/msg/Header"""

    ROS_NAME = "std_msgs/msg/Header"
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
class JointState(IdlStruct, typename=dds_type_name("sensor_msgs/msg/JointState")):
    """sensor_msgs/msg/JointState"""

    ROS_NAME = "sensor_msgs/msg/JointState"
    header: Header = field(default_factory=Header)
    name: sequence[str] = field(default_factory=list)
    position: sequence[float64] = field(default_factory=list)
    velocity: sequence[float64] = field(default_factory=list)
    effort: sequence[float64] = field(default_factory=list)


@dataclass
class MultiArrayDimension(IdlStruct, typename=dds_type_name("std_msgs/msg/MultiArrayDimension")):
    """std_msgs/msg/MultiArrayDimension"""

    ROS_NAME = "std_msgs/msg/MultiArrayDimension"
    label: str = ""
    size: uint32 = 0
    stride: uint32 = 0


@dataclass
class MultiArrayLayout(IdlStruct, typename=dds_type_name("std_msgs/msg/MultiArrayLayout")):
    """std_msgs/msg/MultiArrayLayout"""

    ROS_NAME = "std_msgs/msg/MultiArrayLayout"
    dim: sequence[MultiArrayDimension] = field(default_factory=list)
    data_offset: uint32 = 0


@dataclass
class Float64MultiArray(IdlStruct, typename=dds_type_name("std_msgs/msg/Float64MultiArray")):
    """std_msgs/msg/Float64MultiArray (what a ros2_control forward_command_controller takes)"""

    ROS_NAME = "std_msgs/msg/Float64MultiArray"
    layout: MultiArrayLayout = field(default_factory=MultiArrayLayout)
    data: sequence[float64] = field(default_factory=list)


@dataclass
class Point(IdlStruct, typename=dds_type_name("geometry_msgs/msg/Point")):
    """geometry_msgs/msg/Point"""

    ROS_NAME = "geometry_msgs/msg/Point"
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class PointStamped(IdlStruct, typename=dds_type_name("geometry_msgs/msg/PointStamped")):
    """geometry_msgs/msg/PointStamped"""

    ROS_NAME = "geometry_msgs/msg/PointStamped"
    header: Header = field(default_factory=Header)
    point: Point = field(default_factory=Point)


@dataclass
class KeyValue(IdlStruct, typename=dds_type_name("diagnostic_msgs/msg/KeyValue")):
    """diagnostic_msgs/msg/KeyValue"""

    ROS_NAME = "diagnostic_msgs/msg/KeyValue"
    key: str = ""
    value: str = ""


@dataclass
class DiagnosticStatus(IdlStruct, typename=dds_type_name("diagnostic_msgs/msg/DiagnosticStatus")):
    """diagnostic_msgs/msg/DiagnosticStatus (its ``byte`` level is an octet on the wire)"""

    ROS_NAME = "diagnostic_msgs/msg/DiagnosticStatus"
    OK, WARN, ERROR, STALE = 0, 1, 2, 3  # the .msg file's constants (not fields)
    level: byte = 0
    name: str = ""
    message: str = ""
    hardware_id: str = ""
    values: sequence[KeyValue] = field(default_factory=list)


@dataclass
class DiagnosticArray(IdlStruct, typename=dds_type_name("diagnostic_msgs/msg/DiagnosticArray")):
    """diagnostic_msgs/msg/DiagnosticArray"""

    ROS_NAME = "diagnostic_msgs/msg/DiagnosticArray"
    header: Header = field(default_factory=Header)
    status: sequence[DiagnosticStatus] = field(default_factory=list)


#: every type of this module, by its ROS name
MESSAGES = {
    cls.ROS_NAME: cls
    for cls in (
        Time,
        Header,
        JointState,
        MultiArrayDimension,
        MultiArrayLayout,
        Float64MultiArray,
        Point,
        PointStamped,
        KeyValue,
        DiagnosticStatus,
        DiagnosticArray,
    )
}
