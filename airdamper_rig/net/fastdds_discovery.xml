<?xml version="1.0" encoding="UTF-8" ?>
<!-- The Fast DDS participant profile of every process of the rig on plain DDS (net/isolation.py): Fast DDS's
     defaults, except that a participant announces itself (SPDP) every 0.5 s instead of every 3 s. A node
     whose first exchange with a peer is missed otherwise waits up to 3 s for the next announcement before the
     two match: that was most of a board node's start-up (docs/performance.md, issue 26). -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="airdamper_discovery" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <leaseAnnouncement>
              <sec>0</sec>
              <nanosec>500000000</nanosec>
            </leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
