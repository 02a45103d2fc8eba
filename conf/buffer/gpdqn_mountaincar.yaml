# MountainCar-v0: GP-DQN is best with the shared buffer (thesis, section 5.3): one
# individual reaching the flag helps every other.
defaults:
  - shared
