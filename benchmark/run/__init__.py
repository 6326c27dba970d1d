"""The top layer: the pipelines that wire the stages together (plan, render, observe, evaluate), the executors, the report folder, ``locate``, the budget, the leaderboard and the CLI."""
