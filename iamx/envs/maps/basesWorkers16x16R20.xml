<rts.PhysicalGameState width="16" height="16">
  <terrain>0000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000</terrain>
  <players>
    <rts.Player ID="0" resources="5">
    </rts.Player>
    <rts.Player ID="1" resources="5">
    </rts.Player>
  </players>
  <units>
    <rts.units.Unit type="Resource" ID="0" player="-1" x="15" y="14" resources="25" hitpoints="1">
    </rts.units.Unit>
    <rts.units.Unit type="Base" ID="1" player="0" x="2" y="2" resources="0" hitpoints="10">
    </rts.units.Unit>
    <rts.units.Unit type="Base" ID="2" player="1" x="13" y="13" resources="0" hitpoints="10">
    </rts.units.Unit>
    <rts.units.Unit type="Worker" ID="3" player="0" x="1" y="1" resources="0" hitpoints="1">
    </rts.units.Unit>
    <rts.units.Unit type="Worker" ID="4" player="1" x="14" y="14" resources="0" hitpoints="1">
    </rts.units.Unit>
    <rts.units.Unit type="Resource" ID="5" player="-1" x="0" y="1" resources="20" hitpoints="1">
    </rts.units.Unit>
  </units>
</rts.PhysicalGameState>
