name: lunar
id: LunarLander-v3
max_episode_steps: 1000
