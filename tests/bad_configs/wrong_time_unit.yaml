name: wrong time unit
time:
  end: 8 kPa
