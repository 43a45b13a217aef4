"""The world in virtual time: the platoon model driven with the in-process link, the cycle
core as each defended follower's mode source and a virtual clock; a run's result and its
summary."""
