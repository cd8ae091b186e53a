name: step longer than run
time:
  end: 1 h
  dt: 2 h
