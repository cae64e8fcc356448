"""The user's own robot as a task: a MuJoCo model and a task file (task_file.py) that names the
observation, action, reward and reset; resolved in the compiled model (layout.py) and stepped as a
gymnasium env (env.py). A path ending in .yaml goes wherever an env id goes (ddpg_ros.envs.make_env)."""
