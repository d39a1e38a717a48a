name: mixed
description: every family, the first worlds of the split's seeds for each (pillars on test only)
families: [open_field, barn_mapped, barn_unmapped, corridor, rooms, pillars]
worlds: 20
runs: 2
planners: [dqn, dwa, teb]
