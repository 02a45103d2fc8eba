name: lunar_continuous
id: LunarLanderContinuous-v3
max_episode_steps: 1000
