"""BAORNN on a ROS 2 robot's bus, over Cyclone DDS (ROS 2's middleware) with no ROS installed.

- :mod:`.messages`: the ROS 2 message types the node speaks, written from their ``.msg`` files;
- :mod:`.bus`: the DDS participant, topics and QoS, and the loopback-only configuration used by default;
- :mod:`.link`: the arm on the bus as a :class:`~baornn_torch.plant.Plant` (joint states in, commands out);
- :mod:`.node`: ``baornn-ros``, the controller node;
- :mod:`.sim`: ``baornn-ros-sim``, the project's plant as a ROS 2 robot.

Needs the ``ros`` extra (``pip install baornn_torch[ros]``: the ``cyclonedds`` package).
"""
