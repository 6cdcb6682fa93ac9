<?xml version="1.0" encoding="UTF-8"?>
<!--
  The test session's Fast DDS participants (root conftest.py): UDPv4 on the loopback interface
  only, no shared-memory transport. rmw_fastrtps adds shared memory with LOCALHOST discovery, and
  the tests SIGKILL DDS processes on purpose: a killed peer's segments stay behind and the process
  that shared them can crash later (docs/SAFETY.md). Discovery runs with
  ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET, which this profile keeps on 127.0.0.1.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>loopback_udp</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="de_test_session" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>loopback_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
