<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="clocks3" instantiationToken="{c10c4a3e-9f12-4b7d-8e55-3a6d2f1b0c33}"
  description="a periodic output clock, a triggered input clock and a periodic input clock, in event mode" generationTool="fmulink tests">
  <CoSimulation modelIdentifier="clocks3" canHandleVariableCommunicationStepSize="true" hasEventMode="true"/>
  <DefaultExperiment startTime="0" stopTime="1" stepSize="0.01"/>
  <ModelVariables>
    <Float64 name="time" valueReference="0" causality="independent" variability="continuous"/>
    <Float64 name="period" valueReference="1" causality="parameter" variability="fixed" start="0.1"/>
    <Clock name="out_tick" valueReference="2" causality="output" variability="discrete" intervalVariability="triggered"/>
    <Float64 name="count" valueReference="3" causality="output" variability="discrete" clocks="2"/>
    <Clock name="in_tick" valueReference="4" causality="input" variability="discrete" intervalVariability="triggered"/>
    <Float64 name="u" valueReference="5" causality="input" variability="discrete" clocks="4" start="0"/>
    <Float64 name="held" valueReference="6" causality="output" variability="discrete" clocks="4"/>
    <Float64 name="activations" valueReference="7" causality="output" variability="discrete"/>
    <Clock name="p_tick" valueReference="8" causality="input" variability="discrete" intervalVariability="constant"
      intervalDecimal="0.25" shiftDecimal="0"/>
    <Float64 name="p_count" valueReference="9" causality="output" variability="discrete" clocks="8"/>
    <Float64 name="p_time" valueReference="10" causality="output" variability="discrete" clocks="8"/>
  </ModelVariables>
  <ModelStructure>
    <Output valueReference="2"/>
    <Output valueReference="3"/>
    <Output valueReference="6"/>
    <Output valueReference="7"/>
    <Output valueReference="9"/>
    <Output valueReference="10"/>
    <InitialUnknown valueReference="3"/>
    <InitialUnknown valueReference="6"/>
    <InitialUnknown valueReference="7"/>
    <InitialUnknown valueReference="9"/>
    <InitialUnknown valueReference="10"/>
  </ModelStructure>
</fmiModelDescription>
