"""Training runs: SmolMem through lerobot-train (subprocess, logs, progress, resume)."""
