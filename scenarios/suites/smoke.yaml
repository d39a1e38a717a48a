name: smoke
description: two small worlds, one run each, to check the benchmark end to end (tests, CI)
families: [open_field, barn_mapped]
worlds: 1
runs: 1
planners: [dwa, teb]
