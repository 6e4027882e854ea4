# Section 3.4: start at the entrance, work bed 5, then bed 15, then reach the exit.
start: entrance
goals:
  - {bed: 5, operate: true}
  - {bed: 15, operate: true}
end: exit
