<?xml version="1.0" encoding="UTF-8"?>
<!-- Fast DDS default profile of the PMS nodes (pms_driver.node_tools.default_to_fast_heartbeat):
     a reliable writer sends a heartbeat every 50 ms instead of every 3 s, so a reader
     acknowledges, and gets a lost sample resent, within 50 ms. Not used when you set
     FASTDDS_DEFAULT_PROFILES_FILE or FASTRTPS_DEFAULT_PROFILES_FILE yourself. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="pms_fast_heartbeat" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>50000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
