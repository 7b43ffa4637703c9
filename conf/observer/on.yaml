# @package _global_
controller:
  observer: true
