protocol: café
tree:
  wait: 1 s
