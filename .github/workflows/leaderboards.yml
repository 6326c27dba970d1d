# Regenerates the full leaderboards (every scene, every built-in solver) and commits results/.
# `.ci/run` only checks the CI scene; this job is for projects hosted on GitHub.
name: leaderboards
on:
  push:
    branches: [main]
    paths: ["benchmark/**", "solvers/**", "scenes/**", "pyproject.toml"]
  workflow_dispatch: {}
permissions:
  contents: write
concurrency:
  group: leaderboards
  cancel-in-progress: true
jobs:
  regenerate:
    runs-on: ubuntu-24.04
    timeout-minutes: 120
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with: {python-version: "3.11"}
      - name: LLVM for Mitsuba's CPU renderer
        run: sudo apt-get update && (sudo apt-get install -y libllvm19 || sudo apt-get install -y libllvm18)
      - uses: actions/cache@v4
        with:
          path: data
          key: datasets-${{ hashFiles('scenes/**', 'benchmark/render/**', 'benchmark/sensor.py', 'benchmark/world/occ.py') }}
      - name: Tests
        run: make test
      - name: Regenerate results/
        run: make leaderboard
      - name: Commit results/
        run: |
          git config user.name "occbench-ci"
          git config user.email "occbench-ci@users.noreply.github.com"
          git add results
          git diff --cached --quiet || git commit -m "results: regenerate leaderboards (CI)"
          git push
