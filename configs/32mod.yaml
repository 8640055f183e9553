# Thirty-two modules scattered at random over 12.7 x 11.3 m (the density of 16mod.yaml).
# Run: artpark-swarm up configs/32mod.yaml     Check: artpark-swarm validate configs/32mod.yaml
swarm: thirtytwo
zenoh:
  listen: [tcp/127.0.0.1:7450]    # loopback only
sim:
  dt: 0.01
  control_period: 0.05
  duration: 3000.0
  seed: 32
  join_timeout: 240.0             # thirty-two processes starting on a small machine
  step_timeout: 60.0
robot:
  limits: {v_max: 0.3, omega_max: 1.0, phi_max_deg: 60.0}
  tolerance: {position: 0.005, heading_deg: 1.0}
controller:
  name: docking
perception:
  feedback: beacons
  sigma_deg: 0.1
modules:
  scatter: {n: 32, area: [12.7, 11.3], min_separation: 1.0, seed: 32}
assembly:
  head: auto
  order: auto
