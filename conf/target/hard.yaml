# copy the online constants into the target trees every `interval` updates (the default)
defaults:
  - /schema/target/default@_here_
  - _self_
