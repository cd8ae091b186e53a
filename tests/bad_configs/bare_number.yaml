name: bare number
model:
  height: 6
