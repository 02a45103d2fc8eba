# PPO rarely reaches MountainCar's goal (sparse reward): a teacher below -110 stops the run (use
# teacher=dqn, conf/teacher/tuned/dqn_mountaincar.yaml)
max_frames: 500000
target_return: -110
