"""The locate pipeline: guidance image -> corners -> pose -> gripper targets."""
