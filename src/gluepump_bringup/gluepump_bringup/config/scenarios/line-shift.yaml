# line-shift: an 8 h production shift on the calibrated GMD-A pump (gmd-a, every pump, drive, flowmeter,
# envelope and controller number from there), its glue setpoint following the chips on the belt scale at the
# recipe's ratio (gluepump_bringup.ratio, docs/production.md). The paper's Section 2 describes the line (the
# chips weighed on a belt, then carried to the blender, the glue metered into it) but gives no number for it:
# every number below is a decision, said so, sized to the GMD-A pump's operating point.
extends: gmd-a
name: line-shift
description: "8 h of production on gmd-a: the glue follows the belt scale's chip flow (75 kg/min dry wood, steps of +-20 %, drift, a bunker-empty dropout) at 10 % then 11 % resin solids, 60 s belt to the blender"
duration: 28800.0            # one shift, 8 h
belt_scale:
  chips:
    # decision: 75 kg/min (4.5 t/h) of dry wood: at the recipe below (10 % resin solids on dry wood, a glue mix of
    # 60 % solids at 1.25 kg/L) that needs 75 * 0.10 / (0.60 * 1.25) = 10.0 L/min, gmd-a's operating point (23.5 Hz);
    # a small line, or one layer of a lab line (the GMD-A rig), not a 30 t/h plant
    base: 75.0
    start: 60.0              # decision: the shift starts with the line at rest; the bunker's discharge opens 60 s in (ramp: rise)
    steps:                   # decision: the discharge's speed steps by +-20 % (the issue's figure), every 30-60 min
      times:   [1800.0, 3600.0, 6000.0, 8400.0, 11400.0, 16200.0, 18600.0, 24600.0, 26400.0]
      factors: [1.2,    1.0,    0.8,    1.0,    1.2,     1.0,     0.8,     1.0,     1.2]
      ramp: 20.0             # decision: a discharge screw's or metering belt's speed change takes ~20 s
    drift: {amplitude: 0.03, period: 5400.0}   # decision: +-3 % over 90 min (the chips' bulk density and the bunker's level)
    dropouts:
      starts: [21600.0]      # decision: at 6 h the bunker runs empty
      durations: [300.0]     # decision: 5 min until it is refilled
      fall: 60.0             # decision: the last chips of the pile leave over a minute
      # decision (2026-12-23): the discharge screw starts, at the shift's start and when the refilled bunker reports its
      # level, on the line's start ramp, which a start sequence sets to what its slowest dosing follows: the GMD-A
      # pump's least rise from rest to the line's 10 L/min is 139.7 s (PumpLimits.least_rise: the drive's 0.52 Hz/s at
      # 0.8 of it, the 11.5 s dead time and 31.6 s lag), so 140 s. A faster fill cannot be dosed at its ratio: with 30 s
      # (until 2026-12-23) the start and the restart hold 89 % of the shift's squared ratio error (docs/production.md,
      # the fill block's 30 s row)
      rise: 140.0
  accuracy: 0.01             # decision: class 1 (the issue's 0.5-1 %, the worse end): std of one 0.1 s reading 1 % of the flow
  bias: 0.0                  # decision: a calibrated scale (a calibration error is the scale's, not the loop's)
  seed: 11                   # chosen: seeds the scale's noise
  transport_delay: 60.0      # decision: 30 m of belt from the scale to the blender at 0.5 m/s
setpoint:
  kind: recipe
  max_flow: 19.0             # gmd-a's
  recipe:
    ratio: 0.10              # decision: 10 % resin solids per dry wood (a surface layer's load; 8-12 % typical)
    solids: 0.60             # decision: a UF glue mix (resin of 65 % solids with hardener and water) at 60 % solids
    density: 1.25            # decision: the mix's density, kg/L (UF resin of 65 % solids is ~1.28 kg/L)
    lead: 11.5               # = gmd-a's plant.dead_time: the controller's predictor makes y(t + 11.5 s) follow yd(t)
    smoothing: 60.0          # decision: a 60 s kernel: a 20 % step (2 L/min) is followed at most at 0.073 L/min/s, a third of the pump's 0.22 (0.52 Hz/s x 0.4258 L/min/Hz); lead + 30 s fits in the belt's 60 s
    schedule:                # decision: at 4 h the recipe moves to 11 % (a denser board ordered)
      times: [14400.0]
      ratios: [0.11]
controllers:
  # The SMDSC family's separated integral on a production line (docs/production.md section 4; every other gain is
  # gmd-a's). Their position feedback is weak against a gain change: the law's model inverse -f(x)/k feeds back the
  # flow itself, so a gain error d leaves an error of about y d (measured: +0.8 L/min at 9 L/min after the dropout,
  # where the drift moved 9.4 %), which only the integral removes.
  #  - ki_band 2.0 L/min, decision: the error the drift's full swing leaves without the integral, 10 L/min x 0.2
  #    (+-10 %/h); with gmd-a's 0.5 the integral stayed locked out for ~20 min after the restart (the drift had moved
  #    while the pump stood) and the envelope was lost there;
  #  - ki 0.07 Hz per L/min s, decision: from the drift it must track, 23.5 Hz x 0.1 x 2 pi / 3600 s = 4.1e-3 Hz/s,
  #    over the error allowed for it, 0.06 L/min (0.6 %, inside the 1 % ratio class): gmd-a's 0.0286, tuned on 900 s
  #    runs that never see the hourly drift, leaves +-1.5 % in an hourly wave; twice this (0.137, 0.03 L/min) rings:
  #    on the noise-free chip step of test_ratio its integral mode still swings +-0.02 L/min 5 min after the step and
  #    decays by only ~0.6 per 200 s period (0.07: 0.016, then 0.005, then 1e-4);
  #  - ki_delayed: the integral takes y(t) - yd(t - 11.5 s), so that the wider band and the larger gain never integrate
  #    the lag behind a moving reference; without it the same step swings +-0.17 L/min at ki 0.07 (+-0.64 at 0.137)
  ppc_smdsc: {ki: 0.07, ki_band: 2.0, ki_delayed: true}
  hgo_smdsc: {ki: 0.07, ki_band: 2.0, ki_delayed: true}
  dsc: {ki: 0.07, ki_band: 2.0, ki_delayed: true}
  # SMC and ADRC carry gmd-a's separated integral too: the same two rules (ki_band, ki_delayed), each keeping its own
  # tuned ki. Measured (2026-12-23, with the 140 s start ramp): SMC with gmd-a's band 0.5 lost its envelope for
  # 1083 s after the restart (the SMDSC laws' mechanism above); with the band 2.0 alone it held, ratio RMS 1.43 %,
  # with ki_delayed as well 0.47 %
  smc: {ki_band: 2.0, ki_delayed: true}
  adrc: {ki_band: 2.0, ki_delayed: true}
