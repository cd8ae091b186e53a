name: wrong reduction
domain: {type: interval, length: 500 um, cells: 10}
model:
  reduction: {type: membrane}
