# any Gymnasium id, by itself: `env.id=Pendulum-v1` (scripts/train.py picks this file when the
# id has no conf/env file of its own): the schema's defaults, no tuned settings, the run folder
# named after the id
