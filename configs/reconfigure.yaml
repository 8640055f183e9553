# Reconfiguration: five modules start docked in one chain, split everywhere, disperse over
# 6 x 6 m, hold, and reassemble in reverse order around the old tail.
swarm: reconf
zenoh:
  listen: [tcp/127.0.0.1:7451]    # loopback only
sim:
  dt: 0.01
  control_period: 0.05
  duration: 300.0
  seed: 3
robot:
  limits: {v_max: 0.3, omega_max: 1.0, phi_max_deg: 60.0}
  tolerance: {position: 0.005, heading_deg: 1.0}
controller:
  name: docking
perception:
  feedback: beacons
  sigma_deg: 0.15
  max_range: 8.0
start:
  chain: [m1, m2, m3, m4, m5]
  head_pose: {x: 1.5, y: 0.0, psi_deg: 0.0}
scenario:
  - split: {at: all, clearance: 0.3, speed: 0.15}
  - disperse:
      region: {area: [6.0, 6.0], centre: [0.0, 0.0], min_separation: 1.5, seed: 4}
      time_limit: 90
  - hold: {time: 2.0}
  - reassemble: {order: [m5, m4, m3, m2, m1], time_limit: 150}
