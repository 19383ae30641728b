# Paper modes plus their mirrors and both front legs: 0.2 per expert
# (healthy, one front leg, one rear leg, rear pair, front pair).
faults:
  set:
    - {pattern: no_fail, weight: 0.2}
    - {pattern: LF, weight: 0.1}
    - {pattern: LH, weight: 0.1}
    - {pattern: LH+RH, weight: 0.2}
    - {pattern: RF, weight: 0.1}
    - {pattern: RH, weight: 0.1}
    - {pattern: LF+RF, weight: 0.2}
