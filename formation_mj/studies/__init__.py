"""Studies over many runs: the comparison of policies over a grid of conditions (`compare`,
its contestants `contestants`, statistics `stats`, verdicts `verdicts`, files `report`),
tuning an analytical controller with Optuna (`tune`), the kinematic-vs-physics gap table
(`gap`) and two policies side by side in one video (`side_by_side`). All of them hand their
independent tasks to the one runner, `formation_mj.processes.run_tasks`."""
