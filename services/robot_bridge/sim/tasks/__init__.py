"""One module per disassembly task: fixture geometry, ground truth, pre-grasp and reference skill."""
