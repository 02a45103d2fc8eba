# a teacher saved by an earlier run: its folder (or its teacher.json)
kind: file
path: ???
target_return: null       # refuse a teacher whose recorded return is below this
