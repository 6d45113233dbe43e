"""The multi-process SITL fleet: who runs with which command line (manifest), starting and
stopping processes, restarting a crashed companion (supervisor), the world process and the
lockstep across vehicles."""
