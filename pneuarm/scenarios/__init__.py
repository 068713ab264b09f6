"""Scenarios: named run configurations (``scenarios/*.toml``), their schema, the override
grammar and the runner.

- :mod:`pneuarm.scenarios.schema`: ``load_scenario(name_or_path, sets) -> ScenarioSpec``, from
  what each plant (``pneuarm.plants.<plant>.scenario``) and event type (``pneuarm.sim.events``)
  declares
- :mod:`pneuarm.scenarios.overrides`: the one ``key=value`` grammar
- :mod:`pneuarm.scenarios.reference_tables`: a ``[reference]`` table's keys and its reference
- :mod:`pneuarm.scenarios.run`: ``run_scenario(spec, out_dir)``: the plant's run assembled
  (controllers, adapters, loops), its metrics and timings
"""
