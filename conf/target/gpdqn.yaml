# GP-DQN reads a target network: hard copies by default (conf/target/hard.yaml); target=soft for Polyak
defaults:
  - hard
