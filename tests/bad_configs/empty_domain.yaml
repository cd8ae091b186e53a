name: empty domain
domain:
  type: interval
  length: 0 um
  cells: 10
