# The four modes of the paper / released policies (reference.md §2): 25 % each.
faults:
  set:
    - {pattern: no_fail, weight: 0.25}
    - {pattern: LF, weight: 0.25}
    - {pattern: LH, weight: 0.25}
    - {pattern: LH+RH, weight: 0.25}
