protocol: two documents
tree:
  wait: 1 s
---
tree:
  wait: 2 s

# Expected problems (line:col message), checked by tests/test_protocol_loader.py:
# expect: 4:1 a second YAML document ('---'); a file holds one document
