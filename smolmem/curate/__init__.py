"""Curation of LeRobot v3 datasets: inspect, validate and repair, camera-name and joint-unit normalisation,
VLM task captions, heterogeneous merge and Hub push (`smolmem curate ...`).

Every operation that writes goes through `smolmem.curate.store.edit`: a new dataset, or an atomic in-place
swap with a backup, verified by loading it with `LeRobotDataset` first. LeRobot's own editing functions
(`lerobot.datasets.dataset_tools`) do the work wherever they can.
"""
