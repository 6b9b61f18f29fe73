<?xml version="1.0" encoding="UTF-8"?>
<!-- baornn-ros's default Cyclone DDS configuration: all traffic stays on this machine. It binds the
     loopback interface and allows no multicast. Discovery goes by unicast to the peer 127.0.0.1,
     probing the ports of the first 32 participant indices there (Fast DDS's localhost range) every
     second, for as long as the process runs: Cyclone's defaults probe a configured peer every 30 s
     and stop after 30 s, so a robot driver started later, or restarted, would never be found.
     At start the node adds this machine's own addresses as unicast-only interfaces (Fast DDS
     advertises them, not 127.0.0.1, even with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST).
     For a lab network, point CYCLONEDDS_URI at a file of your own. -->
<CycloneDDS xmlns="https://cdds.io/config" xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance"
            xsi:schemaLocation="https://cdds.io/config https://raw.githubusercontent.com/eclipse-cyclonedds/cyclonedds/master/etc/cyclonedds.xsd">
  <Domain Id="any">
    <General>
      <Interfaces>
        <NetworkInterface address="127.0.0.1"/>
      </Interfaces>
      <AllowMulticast>false</AllowMulticast>
      <DontRoute>true</DontRoute>
    </General>
    <Discovery>
      <ParticipantIndex>auto</ParticipantIndex>
      <MaxAutoParticipantIndex>32</MaxAutoParticipantIndex>
      <SPDPInterval>1s</SPDPInterval>
      <Peers>
        <Peer address="127.0.0.1" PruneDelay="inf"/>
      </Peers>
    </Discovery>
  </Domain>
</CycloneDDS>
