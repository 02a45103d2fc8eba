# copy the online constants into the target trees every `interval` updates
mode: hard
interval: 200
