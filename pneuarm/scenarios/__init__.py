"""Scenarios: named run configurations (``scenarios/*.toml``), their schema, the override
grammar and the runner.

- :mod:`pneuarm.scenarios.schema`: ``load_scenario(name_or_path, sets) -> ScenarioSpec``
- :mod:`pneuarm.scenarios.overrides`: the one ``key=value`` grammar
- :mod:`pneuarm.scenarios.run`: ``run_scenario(spec, out_dir)`` and the metrics
"""
