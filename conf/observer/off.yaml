# @package _global_
controller:
  observer: false
