# Five modules assemble (as configs/5mod.yaml), then the chain drives an S-curve as one robot:
# the head along the path, every follower after its leader, the couplers pinned.
swarm: drive
zenoh:
  listen: [tcp/127.0.0.1:7454]    # loopback only
sim:
  dt: 0.01
  control_period: 0.05
  duration: 300.0
  seed: 5
robot:
  limits: {v_max: 0.3, omega_max: 1.0, phi_max_deg: 60.0}
  tolerance: {position: 0.005, heading_deg: 1.0}
controller:
  name: docking
perception:
  feedback: beacons
  sigma_deg: 0.15
  max_range: 8.0
modules:
  - {id: m1, x: 0.0, y: 0.0, psi_deg: 0.0}
  - {id: m2, x: -1.2, y: 1.5, psi_deg: 20.0}
  - {id: m3, x: -2.5, y: -1.0, psi_deg: -60.0, phi_deg: -15.0}
  - {id: m4, x: -3.0, y: 1.8, psi_deg: 90.0}
  - {id: m5, x: -4.2, y: -0.4, psi_deg: 180.0}
assembly:
  head: m1
  order: auto
scenario:
  - assemble: {head: m1, order: auto}
  - drive:
      speed: 0.1
      length: 4.0
      # curvature [1/m] along the head's path [m]: left, then right, then straight
      curvature: [[0.0, 0.0], [0.5, 2.0], [1.5, 2.0], [2.0, -2.0], [3.0, -2.0], [3.5, 0.0]]
