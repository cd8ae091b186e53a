name: unknown section
domian: {type: interval}
