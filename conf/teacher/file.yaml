# a teacher saved by an earlier run: teacher.path=<its folder (or its teacher.json)>
defaults:
  - /schema/teacher/file@_here_
  - _self_
