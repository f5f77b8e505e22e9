"""PS2.0 data: DMPR label files, dataset layouts, grid targets and the synthetic generator."""
