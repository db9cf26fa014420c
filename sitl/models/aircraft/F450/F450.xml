<?xml version="1.0" ?>
<!--
  JSBSim's shipped F450 quadrotor (jsbsim/aircraft/F450, LGPL), trimmed for sitl:
  - version="2.0": the shipped "3.0" makes JSBSim 1.3 warn on every load;
  - the shipped pilot-input/rate-PID flight control and the IMU/baro/GPS sensor systems are
    dropped: sitl's own cascaded controller (sitl/control.py) writes the four ESC commands
    fcs/cmdEsc{FR,AL,FL,AR}_nd directly, and the sensor systems only printed
    "Failed to tie property" noise. Mass, inertia, geometry, motors, propellers, gear and
    aerodynamics are the shipped files, unchanged.
-->
<fdm_config name="F450" release="ALPHA" version="2.0">
    <fileheader/>
    <metrics file="Metrics.xml"/>
    <mass_balance file="Mass.xml"/>
    <ground_reactions file="Gear.xml"/>
    <propulsion file="Propulsion.xml"/>
    <flight_control file="FlightControl.xml"/>
    <system file="Effectors.xml"/>
    <aerodynamics file="Aero.xml"/>
</fdm_config>
