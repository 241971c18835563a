"""Media: videos encoded from rendered frames (`video`) and the text written on them (`overlay`).
Figures are `formation_mj.pipeline.plots`; frames themselves are `formation_mj.physics.render`."""
