"""Imported by the fork server that starts the plug-in workers (the harness's preload), and only
there: the fork server dies with the process that started it.

A fork server learns that its parent is gone when a pipe from the parent reaches its end, but each
of its children (the workers) holds that pipe's write end too, so it never does while one of them
lives; and each worker waits for the fork server's death (``lifetime.die_with_parent``).  The
kernel's parent-death signal on the fork server itself breaks that circle.  A parent already gone
before this runs is seen the usual way: no worker holds the pipe yet.
"""
from benchmark.core.lifetime import parent_death_signal

parent_death_signal()
