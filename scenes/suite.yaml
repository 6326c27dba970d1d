# The leaderboard's suite: the scenes, seeds and id modes that results/ is measured on.
#
# Every table of results/ names this suite and its version, so that a published figure says what
# it was measured on.  Change `version` whenever an entry here changes (a scene added or removed, a
# seed, a mode) or a scene file changes in a way that moves its figures; `occbench leaderboard`
# refuses a suite whose seed disagrees with its scene file.
suite: occbench-suite
version: "2026.12.2"   # office-panels: a frequency plan below its lines' Nyquist limit, a whiteboard
scenes:
  - {scene: paper-sim, seed: 20261212, mode: oracle}            # the study's simulation, literally
  - {scene: paper-exp, seed: 20261213, mode: oracle}            # the study's room, the table's camera
  - {scene: paper-exp-realistic, seed: 20261217, mode: decoded} # the study's room as it really is
  - {scene: office-panels, seed: 20261218, mode: decoded}       # an office as it is (issue 18)
  - {scene: ci-small, seed: 7, mode: oracle}                    # small and fast: what CI checks
