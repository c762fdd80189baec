<!-- The study's basesWorkers24x24R20.xml with the near pile (x=0, y=1) changed, nothing else: a probe map for the map option of experiments/action_census.py, not a study map. -->
<rts.PhysicalGameState width="24" height="24">
  <terrain>000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000</terrain>
  <players>
    <rts.Player ID="0" resources="5">
    </rts.Player>
    <rts.Player ID="1" resources="5">
    </rts.Player>
  </players>
  <units>
    <rts.units.Unit type="Resource" ID="0" player="-1" x="23" y="22" resources="25" hitpoints="1">
    </rts.units.Unit>
    <rts.units.Unit type="Base" ID="1" player="0" x="2" y="2" resources="0" hitpoints="10">
    </rts.units.Unit>
    <rts.units.Unit type="Base" ID="2" player="1" x="21" y="21" resources="0" hitpoints="10">
    </rts.units.Unit>
    <rts.units.Unit type="Worker" ID="3" player="0" x="1" y="1" resources="0" hitpoints="1">
    </rts.units.Unit>
    <rts.units.Unit type="Worker" ID="4" player="1" x="22" y="22" resources="0" hitpoints="1">
    </rts.units.Unit>
    <rts.units.Unit type="Resource" ID="5" player="-1" x="0" y="1" resources="8" hitpoints="1">
    </rts.units.Unit>
  </units>
</rts.PhysicalGameState>
