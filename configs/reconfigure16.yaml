# Reconfiguration at scale: sixteen modules start docked in one chain, split everywhere,
# disperse over 10 x 10 m, and reassemble in the order of least travel from where they stand.
swarm: reconf16
zenoh:
  listen: [tcp/127.0.0.1:7452]    # loopback only
sim:
  dt: 0.01
  control_period: 0.05
  duration: 600.0
  seed: 16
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
  chain: [m1, m2, m3, m4, m5, m6, m7, m8, m9, m10, m11, m12, m13, m14, m15, m16]
  head_pose: {x: 5.0, y: 0.0, psi_deg: 0.0}
scenario:
  - split: {at: all}
  - disperse:
      region: {area: [10.0, 10.0], centre: [0.0, 0.0], min_separation: 1.5, seed: 16}
      time_limit: 180
  - hold: {time: 2.0}
  - reassemble: {order: auto, head: auto, time_limit: 400}
