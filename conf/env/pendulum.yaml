name: pendulum
id: Pendulum-v1
max_episode_steps: 200
