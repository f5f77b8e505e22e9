"""LaB-CL training (never imported by the node): views, losses, banks, the loop, DDP, plots.

`Trainer(load_train_config("config/train_cpu.yaml"), data_root, out_dir).fit()` is what
`labcl_train` runs.
"""
