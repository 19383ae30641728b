# Paper modes plus partial faults of other kinds: locked and weak joints (extensions, not in the paper).
faults:
  set:
    - {pattern: no_fail, weight: 0.2}
    - {pattern: LF, weight: 0.15}
    - {pattern: LH, weight: 0.15}
    - {pattern: LH+RH, weight: 0.15}
    - {pattern: LF_calf, weight: 0.05, kind: locked}
    - {pattern: LH_calf, weight: 0.05, kind: locked}
    - {pattern: LF_thigh_calf, weight: 0.05, kind: locked}
    - {pattern: LF_thigh, weight: 0.05, kind: weak}
    - {pattern: LH_thigh, weight: 0.05, kind: weak}
    - {pattern: LF_hip, weight: 0.05, kind: weak}
    - {pattern: LH_hip, weight: 0.05, kind: weak}
