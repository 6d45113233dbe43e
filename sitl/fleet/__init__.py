"""The multi-process SITL fleet: who runs with which command line (manifest), starting and
stopping processes, the world process and the lockstep across vehicles."""
