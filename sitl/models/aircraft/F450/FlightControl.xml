<?xml version="1.0" ?>
<!-- ESC commands, normalised 0..1, written by sitl's controller every physics step. -->
<flight_control name="FCS: sitl direct ESC">
  <property value="0.0">fcs/cmdEscFR_nd</property>
  <property value="0.0">fcs/cmdEscAL_nd</property>
  <property value="0.0">fcs/cmdEscFL_nd</property>
  <property value="0.0">fcs/cmdEscAR_nd</property>
</flight_control>
