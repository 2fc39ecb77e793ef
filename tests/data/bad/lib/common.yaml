# A library of subtrees, included by files of the bad corpus.
subtrees:
  rinse:
    doc: a harmless helper
    params: [vial]
    do:
      sequence:
        - pick: {object: "${vial}_pick"}
        - place: {object: "${vial}_stand"}
