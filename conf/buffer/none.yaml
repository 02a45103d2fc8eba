# online updates: each step trains on the transitions just collected (no replay; the default)
defaults:
  - /schema/buffer/default@_here_
  - _self_
