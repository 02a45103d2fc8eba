# online updates: each step trains on the transitions just collected (no replay)
mode: none
