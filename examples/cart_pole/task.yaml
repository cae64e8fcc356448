# ddpg_ros's example task: keep the pole of cart_pole.xml upright (docs/tasks.md explains each key).
model: cart_pole.xml
control_period: 0.02                 # 4 of the model's 5 ms timesteps per action
observation:
  - {joints: [slider, hinge], field: position}
  - {joints: [slider, hinge], field: velocity}
  - {sensors: [pole_gyro]}
action: {actuators: [push]}
reward: reward.py:balance
episode_steps: 500                   # 10 s
reset:
  noise: 0.01
  joints: {hinge: [-0.2, 0.2]}       # the pole starts up to 0.2 rad from upright
