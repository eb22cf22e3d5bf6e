"""Demonstrations by teleoperation in primitive space (`owmm demos record`): the operator nudges the
grasp offset g, picks each primitive C_i and sets c_i, previews each step on the robot at reduced speed
through the trial's own executor and safety monitor, accepts or redoes it, and marks the result.
Accepted, successful demonstrations are written as episodes (agent/episodes.py).

`config` is light (the agent config imports it); `session` holds the recorder, `controls` the keys.
"""
