"""BAORNN on a ROS 2 robot's bus, over Cyclone DDS with no ROS installed (a ROS 2 system on Fast DDS,
ROS 2's default middleware, or on Cyclone DDS reads and writes its topics).

- :mod:`.messages`: the ROS 2 message types the node speaks, written from their ``.msg`` files;
- :mod:`.bus`: the DDS participant, topics and QoS, and the loopback-only configuration used by default;
- :mod:`.link`: the arm on the bus as a :class:`~baornn_torch.plant.Plant` (joint states in, commands out);
- :mod:`.node`: ``baornn-ros``, the controller node: its start, its loop and its results;
- :mod:`.approach`: how it brings the tool onto the path from wherever the arm is;
- :mod:`.streams`: the streamed tip reference and port, checked, the reference followed at a bounded speed;
- :mod:`.reports`: what it says on the bus after each command;
- :mod:`.sim`: ``baornn-ros-sim``, the project's plant as a ROS 2 robot.

Needs the ``ros`` extra (``pip install baornn_torch[ros]``: the ``cyclonedds`` package).
"""
