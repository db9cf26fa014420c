"""sitl: the vehicle side — JSBSim rotorcraft behind MAVLink autopilot endpoints.

skyfleet never imports this package; it reaches vehicles over MAVLink only.
"""
