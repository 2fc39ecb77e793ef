protocol: subtree errors
subtrees:
  inspect:
    params: [vial, lid]
    do:
      sequence:
        - pick: {object: "${lid}_on_vial"}
        - place: {object: "${lid}_regrasp"}
        - pick: {object: "${lid}_regrasp"}
        - view: {object: "${vial}_stand"}
        - capture: {name: $vail}
        - place: {object: "${lid}_on_vial"}
  loop_a:
    do:
      loop_b: {}
  loop_b:
    do:
      loop_a: {}
  sequence:
    do: {wait: 1 s}
tree:
  sequence:
    - inspect: {vial: vial_a, lid: lid_a}
    - inspect: {vial: vial_a}
    - inspect: {vial: vial_a, lidd: lid_a}
    - inspect: {vial: vial_a, lid: lid_c}
    - wait: {duration: lots}
    - pick: {object: $vial}

# Expected problems (line:col message), checked by tests/test_protocol_loader.py:
# expect: 11:27 unknown parameter '$vail' in subtree 'inspect' (did you mean 'vial'?); its parameters: lid, vial
# expect: 15:7 subtree 'loop_b' calls itself (loop_b -> loop_a -> loop_b); recursion is not allowed
# expect: 18:7 subtree 'loop_a' calls itself (loop_a -> loop_b -> loop_a); recursion is not allowed
# expect: 19:3 subtree 'sequence' has the name of a built-in node type; choose another name
# expect: 24:7 subtree 'inspect' is missing argument 'lid'
# expect: 25:7 subtree 'inspect' is missing argument 'lid'
# expect: 25:31 unknown argument 'lidd' for subtree 'inspect' (did you mean 'lid'?); its parameters: lid, vial
# expect: 26:36 pick object: no object 'lid_c_on_vial' in the lab 'simulated bench' (did you mean 'lid_b_on_vial'?) (from '${lid}_on_vial' in subtree 'inspect')
# expect: 26:36 pick object: no object 'lid_c_regrasp' in the lab 'simulated bench' (did you mean 'lid_b_regrasp'?) (from '${lid}_regrasp' in subtree 'inspect')
# expect: 26:36 place object: no object 'lid_c_on_vial' in the lab 'simulated bench' (did you mean 'lid_b_on_vial'?) (from '${lid}_on_vial' in subtree 'inspect')
# expect: 26:36 place object: no object 'lid_c_regrasp' in the lab 'simulated bench' (did you mean 'lid_b_regrasp'?) (from '${lid}_regrasp' in subtree 'inspect')
# expect: 27:24 wait duration: expected a duration such as '30 s' or '1 h', got 'lots' (not a number with a unit)
# expect: 28:22 '$vial' names a subtree parameter, but this is not inside a subtree (write '$$' for a dollar sign)
