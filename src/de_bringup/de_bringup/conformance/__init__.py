"""``de_conform``: a running bench (ours or a user's driver) checked against docs/DRIVER.md."""
