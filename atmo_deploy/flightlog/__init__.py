"""Flight logs: rosbag2-layout MCAP files with px4_msgs / atmo_msgs CDR messages.

Written by the runtime and the emulator, read by ``atmo-sysid``, ROS 2 tools, Foxglove and
``rosbags``::

    with FlightLogWriter("flight.mcap") as log:
        log.write(TOPICS.vehicle_odometry, "px4_msgs/msg/VehicleOdometry", {...}, t_ns)
    log = read_flight_log("flight.mcap")
    rpm = log.arrays(TOPICS.esc_status, "esc.esc_rpm")   # n x 12
"""

from atmo_deploy.flightlog.msgdef import packaged_schema_text, packaged_types
from atmo_deploy.flightlog.reader import FlightLog, read_flight_log
from atmo_deploy.flightlog.topics import TOPIC_TYPES, TOPICS, Topics, topic_pattern
from atmo_deploy.flightlog.writer import FlightLogWriter

__all__ = [
    "TOPICS",
    "TOPIC_TYPES",
    "FlightLog",
    "FlightLogWriter",
    "Topics",
    "packaged_schema_text",
    "packaged_types",
    "read_flight_log",
    "topic_pattern",
]
