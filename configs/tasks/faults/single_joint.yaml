# Healthy (25 %) and every single-joint fault (12 x 6.25 %).
faults:
  set:
    - {pattern: no_fail, weight: 0.25}
    - {pattern: LF_hip, weight: 0.0625}
    - {pattern: RF_hip, weight: 0.0625}
    - {pattern: LH_hip, weight: 0.0625}
    - {pattern: RH_hip, weight: 0.0625}
    - {pattern: LF_thigh, weight: 0.0625}
    - {pattern: RF_thigh, weight: 0.0625}
    - {pattern: LH_thigh, weight: 0.0625}
    - {pattern: RH_thigh, weight: 0.0625}
    - {pattern: LF_calf, weight: 0.0625}
    - {pattern: RF_calf, weight: 0.0625}
    - {pattern: LH_calf, weight: 0.0625}
    - {pattern: RH_calf, weight: 0.0625}
