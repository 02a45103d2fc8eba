# CartPole: short rollouts and bigger minibatches suffice (500 within about 100k frames)
steps: 128
minibatch: 256
max_frames: 300000
eval_every: 5
stop_return: 500
target_return: 475
