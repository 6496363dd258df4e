"""Looking at episodes: MP4 export and Rerun recordings of LeRobot datasets."""
