name: bad cells
domain: {type: rectangle, length: 500 um, width: 20 um, cells: [10, 0]}
