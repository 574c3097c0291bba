# @package _global_
# The paper's scale: 4 room types x 30 scenes (20/5/5), 224x224, 250 episodes per room type
# (conf/config.yaml as it is).
profile: paper
